"""Ramped motion as descriptions, exact and in integers (decisions.md section 8).

How this works. A motor with ``accel`` follows a continuous motion made of a few
phases, each of constant acceleration (at most A) or of constant rate (the
instruction's, ``1 / interval_ns``). Inside a ``RampRun`` positions ``u`` are in
half-steps along the run's ``direction``, counted from the last half-step the
motor made before the run, so its k-th half-step (k = 1 .. count) is the
instant the motion reaches ``u = k``, floored to the nanosecond.

Invariants, which every builder keeps and the tests pin:

- Every phase boundary (time, position, speed) is an exact ``Fraction``: never
  a float, never an irrational number. The one motion whose natural end is
  irrational (a triangle: its peak speed is a square root) is stretched to
  rest on the next whole nanosecond instead, its slow-down a hair gentler
  than A, so times stay rational and a cut anywhere has an exact state.
  (docs/protocol.md gets this case, with a worked example, once ramps are
  wired in.)
- A step time is ``floor(t_v + sigma * sqrt(S(k)))`` (a phase of acceleration,
  ``t_v`` its vertex, S linear in k) or ``floor(c1 * k + c0)`` (a cruise); both
  are evaluated with integer coefficients computed once per phase and one
  ``math.isqrt``: O(1) per step, whatever the count.
- The speed never exceeds ``max(v0, rate)`` (in a creep without a known
  rate, ``max(v0, creep_cap(A))``), no acceleration exceeds A, and a
  motion that ends rests on the whole half-step ``u = count``.
- The creep rule: a motor slowing to rest slower than one half-step from
  rest at A reaches (``v < creep_cap``, about ``v**2 < 2A``) does not slow
  uniformly over up to two half-steps (that took minutes just after a
  start): it speeds up at A and slows down to rest on the same whole
  half-step, as fast as a move there would (``slow_to_rest``; docs/ramps.md).
- From rest at a whole ``t0`` the k-th step is ``t0 + isqrt(floor(2 * k *
  10**18 / A))`` until the rate is reached (section 8).
- A run starts from the exact state the motor is in, except that a state
  whose fractions have grown past ``2**256`` in their denominators (a chain of
  replacements, each during a gentle slow-down, roughly doubles their digits)
  is first settled onto a grid of ``2**-128`` (position down, speed up, both
  by under 3e-39): planning stays O(1) however long the chain. The motion is
  then that of the settled state, exactly; a step time can differ by 1 ns
  from the unsettled one only if that one was within a hair of a whole ns.

Planning cost. A move or a ``U`` from rest (the common case) is planned in
integers (``_from_rest``): the run keeps integer pairs and the step-time
coefficients, answers ``time_of_step``, ``steps_by`` and ``end_ns`` from
them, and makes its ``Fraction`` phases only when they are read (a cut, the
dry run): about 2x a constant-rate plan. A plan from a moving state still
works in ``Fraction``s (some 100 to 170 us; docs/performance.md, "Ramps").
docs/ramps.md explains the arithmetic with examples.

Units: time in ns (``int``, or ``Fraction`` for phase boundaries), speed in
half-steps per ns, acceleration in half-steps per ns**2 (A / 10**18).

Nothing in the engine or the Session uses this module yet (docs/architecture.md); the
Klipper encoding of a run is in ``ramp_fit``.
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


def _floor(x: Fraction) -> int:
    return x.numerator // x.denominator


def _ceil(x: Fraction) -> int:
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


# ----------------------------------------------------------------- the state


@dataclass(frozen=True, slots=True)
class State:
    """A motor's exact motion at instant ``t`` (ns, maybe a fraction).

    ``u`` is the position along ``direction`` past the last half-step made
    (between -1 and 1; 0 at rest, since a motor at rest is on a whole
    half-step), ``v`` the speed (>= 0, half-steps per ns) along ``direction``.
    """

    t: Fraction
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
    """A motor at rest at ``t_ns``."""
    return State(Fraction(t_ns), direction)


# ------------------------------------------------------------------- the run


# What ``time_of_step`` and ``steps_by`` need of each phase, in integers:
# where it ends (``u_end`` as a pair, ``None``: never), its step-time
# coefficients, and when it ends (``t_end`` as a pair).
_StepPlan = tuple[tuple[tuple[int, int] | None, tuple[int, ...], tuple[int, int] | None], ...]
# How its phases are made when first asked for: a module function and its
# arguments (plain values, so a run pickles for the step process).
_Maker = tuple[Callable[..., tuple["Phase", ...]], tuple[object, ...]]
# A run's integer plan: its start (whole ns), its end (whole ns, None: never),
# its _StepPlan and its _Maker.
_Plan = tuple[int, int | None, _StepPlan, _Maker]


@dataclass(frozen=True, slots=True, init=False)
class RampRun:
    """The half-steps of one motor along one direction, as a motion.

    ``count`` is ``None`` for a run without end (unit U). ``rest_at`` is the
    exact instant the motion rests on ``u = count`` (``None``: never);
    ``end_ns`` the first whole ns at or after it, from which the motor is at
    rest. A from-rest run starts at a whole ns.

    A run planned from rest in integers (``_from_rest``) keeps that plan:
    its step times, steps and end are read from it, and its ``t0``, ``u0``,
    ``v0`` and ``phases`` (exact ``Fraction`` boundaries) are made the first
    time they are read (``__getattr__``: until then their slots are empty).
    """

    direction: int
    t0: Fraction
    u0: Fraction
    v0: Fraction
    phases: tuple[Phase, ...]
    count: int | None
    # The integer plan (None for a run planned in Fractions): its start, its
    # end, what its steps need and how its phases are made. Not compared.
    _plan: _Plan | None = field(default=None, init=False, compare=False, repr=False)

    def __init__(  # noqa: PLR0917 (the six values, in the order they always had)
        self,
        direction: int,
        t0: Fraction,
        u0: Fraction,
        v0: Fraction,
        phases: tuple[Phase, ...],
        count: int | None,
    ) -> None:
        put = object.__setattr__
        put(self, "direction", direction)
        put(self, "t0", t0)
        put(self, "u0", u0)
        put(self, "v0", v0)
        put(self, "phases", phases)
        put(self, "count", count)
        put(self, "_plan", None)

    @classmethod
    def _planned(  # noqa: PLR0917 (private: the planner's one call)
        cls,
        direction: int,
        t0: int,
        count: int | None,
        end_ns: int | None,
        steps: _StepPlan,
        make: _Maker,
    ) -> RampRun:
        """A run from rest at whole ``t0`` resting on ``count`` at whole ``end_ns``."""
        run = object.__new__(cls)
        _SET_DIRECTION(run, direction)  # the slots' own setters: the fastest way past frozen
        _SET_COUNT(run, count)
        _SET_PLAN(run, (t0, end_ns, steps, make))
        return run

    def __getattr__(self, name: str) -> object:
        """``t0``, ``u0``, ``v0`` and ``phases`` of an integer plan, made when first read."""
        value: object
        if name in ("u0", "v0"):  # from rest
            value = ZERO
        elif name == "t0":
            value = Fraction(object.__getattribute__(self, "_plan")[0])
        elif name == "phases":
            function, args = object.__getattribute__(self, "_plan")[3]
            value = function(*args)
        else:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        object.__setattr__(self, name, value)  # a cache: the value is the same
        return value

    def __reduce__(self) -> tuple[object, ...]:
        # Pickled (the step process, realtime/wire.py) with its integer plan.
        plan = self._plan
        made = {} if plan else {"t0": self.t0, "phases": self.phases}
        return (_ramp_run_from, (self.direction, self.u0, self.v0, self.count, made, plan))

    @property
    def rest_at(self) -> Fraction | None:
        if self.count is None:
            return None
        plan = self._plan
        if plan is not None and plan[1] is not None:
            return Fraction(plan[1])
        return self.phases[-1].t_end if self.phases else self.t0

    @property
    def end_ns(self) -> int | None:
        if self._plan is not None:
            return self._plan[1]
        rest = self.rest_at
        return None if rest is None else _ceil(rest)

    @property
    def last_step_ns(self) -> int | None:
        """When the last step is due (``None``: no end, or no step)."""
        if self.count is None or self.count == 0:
            return None
        return self.time_of_step(self.count)

    def phase_of_step(self, k: int) -> Phase:
        """The phase in which the motion reaches ``u = k`` (the first, at a boundary)."""
        for phase in self.phases:
            end = phase.u_end
            if end is None or k <= end:
                return phase
        raise ValueError(f"step {k} is past the run's {self.count} steps")

    def time_of_step(self, k: int) -> int:
        """When step ``k`` (1-based) is due: O(1), exact (section 8)."""
        count = self.count
        if k < 1 or (count is not None and k > count):
            raise ValueError(f"step {k} is not in 1..{count}")
        plan = self._plan
        if plan is None:
            return self.phase_of_step(k).step_ns(k)
        for end, coefficients, _ in plan[2]:
            if end is None or k * end[1] <= end[0]:
                return _step_time(coefficients, k)
        raise ValueError(f"step {k} is past the run's {count} steps")

    def _phase_at(self, t: Fraction) -> Phase | None:
        for phase in self.phases:
            if phase.t_end is None or t < phase.t_end:
                return phase
        return None

    def position_at(self, t: int | Fraction) -> Fraction:
        """The exact position ``u`` at ``t`` (``u0`` before the start)."""
        t = Fraction(t)
        if t <= self.t0:
            return self.u0
        phase = self._phase_at(t)
        if phase is None:  # at rest on the last step
            return Fraction(self.count or 0)
        return phase.position(t)

    def speed_at(self, t: int | Fraction) -> Fraction:
        """The exact speed (half-steps per ns) at ``t``."""
        t = Fraction(t)
        if t <= self.t0:
            return self.v0
        phase = self._phase_at(t)
        return ZERO if phase is None else phase.speed(t)

    def steps_by(self, t_ns: int) -> int:
        """How many steps are due at or before ``t_ns``: those reached before ``t_ns + 1``."""
        if self.count == 0:
            return 0
        if self._plan is not None:
            return self._steps_by(t_ns + 1)
        rest = self.rest_at
        if rest is not None and t_ns + 1 > rest:
            return self.count or 0
        reached = self.position_at(t_ns + 1)
        due = max(0, _ceil(reached) - 1)
        return due if self.count is None else min(due, self.count)

    def _steps_by(self, x: int) -> int:
        """``steps_by(x - 1)`` from the integer plan: ``ceil(u(x)) - 1``, in integers.

        Inside a phase, the position at ``x`` inverts the step time: with
        ``X = q x - p``, ``u = (d X**2 - beta) / alpha`` (a cruise: ``(d x -
        n0) / n1``).
        """
        count = self.count
        assert self._plan is not None
        t0, end_ns, steps, _ = self._plan
        if end_ns is not None and x > end_ns:
            return count or 0
        if x <= t0:
            return 0
        for _, c, t_end in steps:
            if t_end is None or x * t_end[1] <= t_end[0]:  # the phase's u(t) holds at its ends
                if len(c) == 3:
                    n1, n0, d = c
                    due = -((n0 - d * x) // n1) - 1
                else:
                    p, q, alpha, beta, d, _ = c
                    gap = q * x - p
                    due = -((beta - d * gap * gap) // alpha) - 1
                due = max(0, due)
                return due if count is None else min(due, count)
        return count or 0

    def cut(self, t_ns: int) -> tuple[int, State]:
        """The run stopped at ``t_ns``: the steps it keeps, and the exact state then.

        The kept steps are those due at or before ``t_ns`` (section 3); the
        state's ``u`` is counted from the last of them (it is below 0 when that
        step was due at ``t_ns`` but reached a fraction of a ns later).
        """
        kept = self.steps_by(t_ns)
        u = self.position_at(t_ns) - kept
        v = self.speed_at(t_ns)
        if v == 0:
            u = ZERO
        return kept, State(Fraction(t_ns), self.direction, u, v)

    def state_at_end(self) -> State:
        """The state once the run is over (at rest at ``end_ns``)."""
        end = self.end_ns
        if end is None:
            raise ValueError("a run without end has no end state")
        return State(Fraction(end), self.direction)


_SET_DIRECTION: Callable[[RampRun, object], None] = vars(RampRun)["direction"].__set__
_SET_COUNT: Callable[[RampRun, object], None] = vars(RampRun)["count"].__set__
_SET_PLAN: Callable[[RampRun, object], None] = vars(RampRun)["_plan"].__set__


def _ramp_run_from(  # noqa: PLR0917
    direction: int,
    u0: Fraction,
    v0: Fraction,
    count: int | None,
    made: dict[str, object],
    plan: _Plan | None,
) -> RampRun:
    """A pickled ``RampRun`` back, with its integer plan if it had one."""
    run = object.__new__(RampRun)
    put = object.__setattr__
    values: dict[str, object] = {"direction": direction, "u0": u0, "v0": v0, "count": count}
    values.update(made)
    values["_plan"] = plan
    for name, value in values.items():
        put(run, name, value)
    return run


def _run(
    start: State, direction: int, pieces: list[tuple[Fraction, Fraction | None]], count: int | None
) -> RampRun:
    """Integrate ``(acc, duration)`` pieces from ``start`` into a run."""
    t, u, v = start.t, start.u, start.v
    phases = []
    for acc, duration in pieces:
        if duration is None:  # a cruise without end: the last phase
            phases.append(_phase(t, u, v, acc, None))
            break
        if duration <= 0:
            continue
        phase = _phase(t, u, v, acc, t + duration)
        phases.append(phase)
        assert phase.t_end is not None and phase.u_end is not None
        t, u, v = phase.t_end, phase.u_end, v + acc * duration
    run = RampRun(direction, start.t, start.u, start.v, tuple(phases), count)
    if count is not None:  # the invariants every ended motion keeps
        assert u == count and v == 0, (u, v, count)
    return run


def _from_rest_start(state: State, direction: int) -> State:
    """A from-rest run starts at a whole ns (the first one at or after the rest)."""
    return State(Fraction(_ceil(state.t)), direction)


def _from_rest(
    t0: int, direction: int, count: int | None, interval_ns: int, accel: Fraction
) -> RampRun:
    """The fastest motion from rest at whole ``t0``, in integers (``count`` None: unit U).

    The same motion the general planner (``_pieces_to_rest``, ``keep_rate``)
    makes from rest, each boundary written down as an integer pair and each
    phase's step-time integers given at once, instead of some 60 ``Fraction``
    operations. With ``a = P / Q`` (half-steps per ns**2) and ``I`` the
    interval, the speed-up lasts ``Q / (P I)`` ns over ``Q / (2 P I**2)``
    half-steps, and step k of it is at ``t0 + isqrt(2 k Q // P)``.

    A trapezoid (``Q <= n P I**2``) rests on n at ``t0 + n I + E``, ``E =
    ceil(Q / (P I))``: its cruise lasts ``n I - E`` ns and its slow-down
    ``M / (P I)``, ``M = 2 P I E - Q``, at ``P / M``. A triangle rests at
    ``t0 + T``, ``T = ceil(sqrt(4 n Q / P))``: up for ``2 n Q / (P T)`` to
    ``2 n / T``, then down at ``2 n P / L``, ``L = P T**2 - 2 n Q``.
    """
    pa, qa, iv = accel.numerator, accel.denominator, interval_ns  # P, Q and I of the docstring
    piv = pa * iv
    speed_up = (t0, 1, 2 * qa, 0, pa, 1)  # t0 + isqrt(2 k Q // P)
    if count is None or count * piv * iv >= qa:  # the rate is reached
        up_end_u = (qa, 2 * piv * iv)
        cruise_k = (2 * piv * iv, 2 * piv * t0 + qa, 2 * piv)  # t0 + k I + Q / (2 P I)
        if count is None:
            return RampRun._planned(
                direction,
                t0,
                None,
                None,
                ((up_end_u, speed_up, (t0 * piv + qa, piv)), (None, cruise_k, None)),
                (_trapezoid_phases, (t0, None, interval_ns, accel, speed_up, cruise_k, ())),
            )
        e = -(-qa // piv)
        cruising = count * iv - e
        m = 2 * piv * e - qa
        end = t0 + count * iv + e
        down_k = (end, 1, -2 * m, 2 * count * m, pa, -1)  # end - ceil(sqrt(2 (n - k) M / P))
        up_end_t = (t0 * piv + qa, piv)
        last = ((count, 1), down_k, (end, 1))
        steps: _StepPlan
        if cruising == 0:
            steps = ((up_end_u, speed_up, up_end_t), last)
        else:
            cruise_end = ((qa + 2 * piv * cruising, 2 * piv * iv), cruise_k)
            steps = (
                (up_end_u, speed_up, up_end_t),
                (*cruise_end, (up_end_t[0] + cruising * piv, piv)),
                last,
            )
        return RampRun._planned(
            direction,
            t0,
            count,
            end,
            steps,
            (_trapezoid_phases, (t0, count, interval_ns, accel, speed_up, cruise_k, down_k)),
        )
    four_nq = 4 * count * qa
    span = math.isqrt(four_nq // pa)
    if span * span * pa != four_nq:
        span += 1
    ell = pa * span * span - 2 * count * qa
    end = t0 + span
    down_k = (end, 1, -ell, count * ell, pa * count, -1)  # end - ceil(sqrt((n - k) L / (P n)))
    peak_u = (2 * count * count * qa, pa * span * span)
    return RampRun._planned(
        direction,
        t0,
        count,
        end,
        (
            (peak_u, speed_up, (t0 * pa * span + 2 * count * qa, pa * span)),
            ((count, 1), down_k, (end, 1)),
        ),
        (_triangle_phases, (t0, count, span, accel, speed_up, down_k)),
    )


def _trapezoid_phases(  # noqa: PLR0917
    t0: int,
    count: int | None,
    iv: int,
    accel: Fraction,
    speed_up: tuple[int, ...],
    cruise_k: tuple[int, ...],
    down_k: tuple[int, ...],
) -> tuple[Phase, ...]:
    """The phases of ``_from_rest``'s trapezoid (or endless cruise), exact."""
    pa, qa = accel.numerator, accel.denominator
    piv = pa * iv
    up_end_t, up_end_u = Fraction(t0 * piv + qa, piv), Fraction(qa, 2 * piv * iv)
    rate = Fraction(1, iv)
    up = Phase(Fraction(t0), ZERO, ZERO, accel, up_end_t, up_end_u, _k=speed_up)
    if count is None:
        return (up, Phase(up_end_t, up_end_u, rate, ZERO, None, None, _k=cruise_k))
    e = -(-qa // piv)
    cruising = count * iv - e
    m = 2 * piv * e - qa
    end = Fraction(t0 + count * iv + e)
    down_t = Fraction(t0 * piv + qa + cruising * piv, piv)
    down_u = Fraction(qa + 2 * piv * cruising, 2 * piv * iv)
    down = Phase(down_t, down_u, rate, Fraction(-pa, m), end, Fraction(count), _k=down_k)
    if cruising == 0:
        return (up, down)
    return (up, Phase(up_end_t, up_end_u, rate, ZERO, down_t, down_u, _k=cruise_k), down)


def _triangle_phases(  # noqa: PLR0917
    t0: int,
    count: int,
    span: int,
    accel: Fraction,
    speed_up: tuple[int, ...],
    down_k: tuple[int, ...],
) -> tuple[Phase, ...]:
    """The phases of ``_from_rest``'s triangle, exact."""
    pa, qa = accel.numerator, accel.denominator
    ell = pa * span * span - 2 * count * qa
    peak_t = Fraction(t0 * pa * span + 2 * count * qa, pa * span)
    peak_u = Fraction(2 * count * count * qa, pa * span * span)
    up = Phase(Fraction(t0), ZERO, ZERO, accel, peak_t, peak_u, _k=speed_up)
    down_v, down_acc = Fraction(2 * count, span), Fraction(-2 * count * pa, ell)
    end = Fraction(t0 + span)
    down = Phase(peak_t, peak_u, down_v, down_acc, end, Fraction(count), _k=down_k)
    return (up, down)


# ------------------------------------------------------------------- builders


def creep_cap(accel: Fraction, interval_ns: int | None = None) -> Fraction:
    """The top speed of a creep (see ``slow_to_rest``): a rational hair under ``sqrt(2A)``.

    ``sqrt(2A)`` is the speed one half-step from rest at A reaches, usually
    irrational: the cap is it floored onto a ``10**-18`` half-step/ns grid,
    and never above the instruction's rate when one is known.
    """
    cap = Fraction(math.isqrt(_floor(2 * accel * CREEP_GRID * CREEP_GRID)), CREEP_GRID)
    if interval_ns is not None:
        cap = min(cap, rate_of(interval_ns))
    return cap


def _creep_pieces(
    state: State, target: int, accel: Fraction, cap: Fraction
) -> list[tuple[Fraction, Fraction | None]] | None:
    """A creep to ``target``: up at A to a peak, then uniformly down to rest on it.

    The peak is that of the fastest such motion (a triangle, its end stretched
    to the next whole ns like every triangle) or ``cap`` if that is lower.
    ``None`` when speeding up would not help (the uniform slow-down is then
    the rule).
    """
    u, v, a = state.u, state.v, accel
    distance = target - u
    if v >= cap:
        return None
    if cap * cap <= a * distance + v * v / 2:  # the cap is reached: up to it, uniformly down
        up = (cap - v) / a
        down = 2 * (distance - (cap * cap - v * v) / (2 * a)) / cap
        return [(a, up), (-cap / down, down)]
    # A triangle: peak w with w**2 = a D + v**2 / 2, ends (2 w - v) / a later.
    end = _ceil_plus_sqrt(state.t - v / a, (4 * a * distance + 2 * v * v) / (a * a))
    span = end - state.t
    up = (2 * distance - v * span) / (v + a * span)
    if up <= 0:
        return None
    peak = v + a * up
    return [(a, up), (-peak / (span - up), span - up)]


def slow_to_rest(state: State, accel: Fraction, interval_ns: int | None = None) -> RampRun:
    """From ``state``, rest on the first whole half-step at or beyond ``u + v**2 / 2A``.

    The slow-down is uniform, at ``v**2 / (2 d)`` <= A over the ``d``
    half-steps to that step (section 8), unless the motor is slower than
    one half-step from rest at A reaches (``v < creep_cap``, about
    ``v**2 < 2A``): it then creeps, speeding up at A and slowing down to
    rest on that step (``_creep_pieces``; docs/ramps.md), never faster than
    the rate of ``interval_ns`` when given. A uniform slow-down at such a
    speed would take up to ``2 / v`` (minutes, cut just after a start).
    """
    state = state.settled()
    if state.at_rest:
        return _run(state, state.direction, [], 0)
    target = _ceil(state.u + state.v * state.v / (2 * accel))
    pieces = _creep_pieces(state, target, accel, creep_cap(accel, interval_ns))
    if pieces is None:
        distance = target - state.u
        deceleration = state.v * state.v / (2 * distance)
        pieces = [(-deceleration, 2 * distance / state.v)]
    return _run(state, state.direction, pieces, target)


def _turned(
    state: State, direction: int, accel: Fraction, interval_ns: int
) -> tuple[list[RampRun], State]:
    """The slow-down to rest a motor moving against ``direction`` makes first, and the state after.

    No run (and ``state`` settled) when it is at rest or already moving along ``direction``.
    """
    state = state.settled()
    if state.at_rest or state.direction == direction:
        return [], state
    run = slow_to_rest(state, accel, interval_ns)
    return [run], run.state_at_end()


def _minimal_end(state: State, n: int, accel: Fraction, rate: Fraction) -> int:
    """The first whole ns at or after the end of the fastest motion to rest on ``n``."""
    t0, u0, v0, a, vc = state.t, state.u, state.v, accel, rate
    distance = n - u0
    if v0 > vc:  # slow to the rate at A, cruise, stop at A
        return _ceil(t0 + (v0 - vc) / a + (distance - v0 * v0 / (2 * a)) / vc + vc / a)
    d_up = (vc * vc - v0 * v0) / (2 * a)
    d_down = vc * vc / (2 * a)
    if d_up + d_down <= distance:  # a trapezoid
        return _ceil(t0 + (vc - v0) / a + (distance - d_up - d_down) / vc + vc / a)
    # A triangle: peak w with w**2 = a * D + v0**2 / 2, end t0 + (2 w - v0) / a.
    return _ceil_plus_sqrt(t0 - v0 / a, (4 * a * distance + 2 * v0 * v0) / (a * a))


def _pieces_to_rest(
    state: State, n: int, accel: Fraction, rate: Fraction
) -> list[tuple[Fraction, Fraction | None]]:
    """The phases that rest on ``u = n`` at ``_minimal_end`` (whole ns), exactly.

    Needs ``n - u >= v**2 / 2A`` (it can stop there). The first phase is at
    +-A toward the rate; only the last slow-down may be gentler than A.
    """
    t0, u0, v0, a, vc = state.t, state.u, state.v, accel, rate
    distance = n - u0
    duration = _minimal_end(state, n, a, vc) - t0
    # 1. Change to the rate at A, cruise, then the slow-down that fits.
    change = abs(vc - v0) / a
    left_t = duration - change
    left_d = distance - (v0 + vc) * change / 2
    if left_t >= 0 and left_d >= 0:
        down = 2 * (vc * left_t - left_d) / vc
        cruise = left_t - down
        if cruise >= 0 and down > 0:
            return [(a if vc > v0 else -a, change), (ZERO, cruise), (-vc / down, down)]
    # 2. No cruise: at A to a speed w, then the uniform slow-down that fits.
    if 2 * distance >= v0 * duration:
        up = (2 * distance - v0 * duration) / (v0 + a * duration)
        peak = v0 + a * up
        assert peak <= max(v0, vc)
        return [(a, up), (-peak / (duration - up), duration - up)]
    w = (2 * a * distance - v0 * v0) / (a * duration - v0)
    down_first = (v0 - w) / a
    pieces: list[tuple[Fraction, Fraction | None]] = [(-a, down_first)]
    if w > 0:
        rest = duration - down_first
        pieces.append((-w / rest, rest))
    return pieces


def move(
    state: State, direction: int, count: int, interval_ns: int, accel: Fraction
) -> tuple[RampRun, ...]:
    """``H``/``D``/``I``: ``count`` half-steps along ``direction``, ending at rest on the last.

    From rest, or from ``state``'s motion: the same direction changes speed
    at A with no stop; the other direction first slows to rest. A motor too
    fast to stop within the move rests beyond its end and comes back. The
    runs follow each other (each starts when the one before it ends), and
    their steps, after a slow-down the other way, add up to ``count`` along
    ``direction``.
    """
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    if interval_ns < 1:
        rate_of(interval_ns)  # the error
    t = state.t
    if count and not state.v.numerator:  # from rest: the integer plan
        return (_from_rest(-(-t.numerator // t.denominator), direction, count, interval_ns, accel),)
    runs, state = _turned(state, direction, accel, interval_ns)
    if state.at_rest:
        if count > 0:
            return (*runs, _from_rest(_ceil(state.t), direction, count, interval_ns, accel))
        state = _from_rest_start(state, direction)
        return (*runs, _run(state, direction, [], 0))
    rate = rate_of(interval_ns)
    stopping = state.v * state.v / (2 * accel)
    if count - state.u < stopping:  # too fast: overshoot, then come back
        over = slow_to_rest(state, accel, interval_ns)
        back = (over.count or 0) - count
        return (*runs, over, *move(over.state_at_end(), -direction, back, interval_ns, accel))
    runs.append(_run(state, direction, _pieces_to_rest(state, count, accel, rate), count))
    return tuple(runs)


def to_zero(state: State, counter: int, interval_ns: int, accel: Fraction) -> tuple[RampRun, ...]:
    """``I``: back to counter 0 like an ``H`` move, ending at rest on 0.

    ``counter`` is the motor's counter at ``state`` (the steps it has made).
    A motor moving away from 0 (or moving while on 0) first slows to rest,
    and the way back counts the steps of that slow-down too; one moving
    toward 0 too fast to stop on it overshoots and comes back (``move``).
    """
    state = state.settled()
    runs: list[RampRun] = []
    if not state.at_rest and (counter == 0 or (counter > 0) == (state.direction > 0)):
        runs.append(slow_to_rest(state, accel, interval_ns))
        counter += state.direction * (runs[-1].count or 0)
        state = runs[-1].state_at_end()
    direction = -1 if counter > 0 else 1
    return (*runs, *move(state, direction, abs(counter), interval_ns, accel))


def keep_rate(
    state: State, direction: int, interval_ns: int, accel: Fraction
) -> tuple[RampRun, ...]:
    """``U``: change to the rate at A (after a stop if the direction changes) and keep it."""
    rate = rate_of(interval_ns)
    runs, state = _turned(state, direction, accel, interval_ns)
    if state.at_rest:
        return (*runs, _from_rest(_ceil(state.t), direction, None, interval_ns, accel))
    change = abs(rate - state.v) / accel
    pieces: list[tuple[Fraction, Fraction | None]] = [
        (accel if rate > state.v else -accel, change),
        (ZERO, None),
    ]
    runs.append(_run(state, direction, pieces, None))
    return tuple(runs)


def fastest_reach(
    state: State, duration_ns: int | Fraction, interval_ns: int, accel: Fraction
) -> Fraction | None:
    """The farthest ``u`` a motion from ``state`` can rest at by ``state.t + duration_ns``.

    Speed changes to the rate at A, cruises, stops at A. ``None`` if it
    cannot be at rest by then at all.
    """
    a, vc, v0 = accel, rate_of(interval_ns), state.v
    span = Fraction(duration_ns)
    if v0 > vc:
        if span < v0 / a:
            return None
        return state.u + v0 * v0 / (2 * a) + vc * (span - v0 / a)
    change, down = (vc - v0) / a, vc / a
    if span >= change + down:
        return state.u + (v0 + vc) * change / 2 + vc * (span - change - down) + vc * down / 2
    up = (a * span - v0) / (2 * a)
    if up < 0:
        return None
    peak = v0 + a * up
    return state.u + (v0 + peak) * up / 2 + peak * (span - up) / 2


def timed(
    state: State, direction: int, duration_ns: int, interval_ns: int, accel: Fraction
) -> tuple[RampRun, ...]:
    """``S``: the half-steps of the fastest motion at rest again by ``t0 + duration_ns``.

    Made like an ``H`` move of that many (rounded down). A motor moving its
    way that cannot rest on a whole half-step by then slows to rest instead.
    The instruction itself ends at ``t0 + duration_ns`` (the engine's part).
    """
    deadline = state.t + duration_ns
    runs, state = _turned(state, direction, accel, interval_ns)
    if state.at_rest:
        state = _from_rest_start(state, direction)
    reach = fastest_reach(state, max(ZERO, deadline - state.t), interval_ns, accel)
    stopping = state.u + state.v * state.v / (2 * accel)
    if reach is None or _floor(reach) < stopping:
        if state.at_rest:
            return (*runs, _run(state, direction, [], 0))
        return (*runs, slow_to_rest(state, accel, interval_ns))
    return (*runs, *move(state, direction, _floor(reach), interval_ns, accel))
