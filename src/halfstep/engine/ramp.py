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
coefficients, counted from its start, answers ``time_of_step``, ``steps_by``
and ``end_ns`` from them, and makes its ``Fraction`` phases only when they
are read (a cut, the dry run): under 2x a constant-rate plan. From a moving
state, a move (a change to its rate, a cruise and a slow-down, or a
triangle), the uniform slow-down to rest and a ``U`` are planned the same
way (``ramp_moving``: integers over the state's own denominators, some 10 to
25 us); a move that must first slow down at A and then more gently, a
creep, or a state at a fractional instant still works in ``Fraction`` s
(some 100 to 170 us; docs/performance.md, "Ramps").
docs/ramps.md explains the arithmetic with examples.

Units: time in ns (``int``, or ``Fraction`` for phase boundaries), speed in
half-steps per ns, acceleration in half-steps per ns**2 (A / 10**18).

The engine plans with it through ``engine/ramping.py``; the Klipper encoding
of a run is in ``ramp_fit``. The ``Phase``, its integers and the ``State``
live in ``ramp_phase``, the ``RampRun`` in ``ramp_run`` (this module
re-exports them), the integer plans from a moving state in ``ramp_moving``;
the planners are here.
"""

from __future__ import annotations

import math
from fractions import Fraction

from halfstep.engine import ramp_moving
from halfstep.engine.ramp_phase import (
    CREEP_GRID,
    NS2_PER_S2,
    NS_PER_S,
    SETTLE_ABOVE,
    SETTLE_GRID,
    ZERO,
    Phase,
    State,
    _absolute,
    _ceil,
    _ceil_plus_sqrt,
    _floor,
    accel_per_ns2,
    at_rest,
    rate_of,
)
from halfstep.engine.ramp_run import RampRun, _Plan, _planned, _run, _StepEntry, _StepPlan

# The public names, some of them defined in ramp_phase and ramp_run (the
# module was split for size; these stay importable from here).
__all__ = [
    "CREEP_GRID",
    "NS2_PER_S2",
    "NS_PER_S",
    "SETTLE_ABOVE",
    "SETTLE_GRID",
    "ZERO",
    "Phase",
    "RampRun",
    "State",
    "accel_per_ns2",
    "at_rest",
    "creep_cap",
    "fastest_reach",
    "keep_rate",
    "move",
    "rate_of",
    "slow_to_rest",
    "timed",
    "to_zero",
]


def _from_rest_start(state: State, direction: int) -> State:
    """A from-rest run starts at a whole ns (the first one at or after the rest)."""
    return State(Fraction(_ceil(state.t)), direction)


# ``_from_rest``'s integers that depend on neither ``t0`` nor the count, per
# ``(P, Q, I)``: ``P I``, ``E``, ``M``, the speed-up's step-time integers, its
# entry of the step plan, the cruise's, and step 1's time from ``t0`` if a
# speed-up to the rate reaches it (``None``: it is in the cruise). A bounded
# memo of plain integers (a motor keeps its A and an arm has few intervals).
_Constants = tuple[int, int, int, tuple[int, ...], _StepEntry, tuple[int, ...], int | None]
_CONSTANTS: dict[tuple[int, int, int], _Constants] = {}
_CONSTANTS_MAX = 512


def _constants(pa: int, qa: int, iv: int) -> _Constants:
    """The count-free integers of ``_from_rest`` for ``a = pa / qa`` and interval ``iv``."""
    key = (pa, qa, iv)
    found = _CONSTANTS.get(key)
    if found is not None:
        return found
    piv = pa * iv
    e = -(-qa // piv)
    speed_up = (0, 1, 2 * qa, 0, pa, 1)  # isqrt(2 k Q // P)
    up: _StepEntry = ((qa, 2 * piv * iv), speed_up, (qa, piv))  # ends at Q / (P I)
    cruise_k = (2 * piv * iv, qa, 2 * piv)  # k I + Q / (2 P I)
    first = math.isqrt(2 * qa // pa) if qa >= 2 * piv * iv else None
    made = (piv, e, 2 * piv * e - qa, speed_up, up, cruise_k, first)
    if len(_CONSTANTS) >= _CONSTANTS_MAX:
        _CONSTANTS.clear()
    _CONSTANTS[key] = made
    return made


def _from_rest(
    t0: int, direction: int, count: int | None, interval_ns: int, accel: Fraction
) -> RampRun:
    """The fastest motion from rest at whole ``t0``, in integers (``count`` None: unit U).

    The same motion the general planner (``_pieces_to_rest``, ``keep_rate``)
    makes from rest, each boundary written down as an integer pair and each
    phase's step-time integers given at once, instead of some 60 ``Fraction``
    operations; the step plan counts time from ``t0`` (``ramp_run._planned``),
    so its integers for a speed-up and a cruise are the same for every move
    with this A and interval (``_constants``). With ``a = P / Q``
    (half-steps per ns**2) and ``I`` the interval, the speed-up lasts ``Q /
    (P I)`` ns over ``Q / (2 P I**2)`` half-steps, and step k of it is at
    ``t0 + isqrt(2 k Q // P)``.

    A trapezoid (``Q <= n P I**2``) rests on n at ``t0 + n I + E``, ``E =
    ceil(Q / (P I))``: its cruise lasts ``n I - E`` ns and its slow-down
    ``M / (P I)``, ``M = 2 P I E - Q``, at ``P / M``. A triangle rests at
    ``t0 + T``, ``T = ceil(sqrt(4 n Q / P))``: up for ``2 n Q / (P T)`` to
    ``2 n / T``, then down at ``2 n P / L``, ``L = P T**2 - 2 n Q``.
    """
    pa, qa, iv = accel.numerator, accel.denominator, interval_ns  # P, Q and I of the docstring
    constants = _CONSTANTS.get((pa, qa, iv)) or _constants(pa, qa, iv)
    piv, e, m, speed_up, up, cruise_k, first = constants
    if first is not None:
        first += t0
    if count is None:
        plan: _Plan = (t0, None, (up, (None, cruise_k, None)), _trapezoid_phases, iv, accel, first)
        return _planned(direction, None, plan)
    if count * piv * iv >= qa:  # the rate is reached: a trapezoid
        cruising = count * iv - e
        end = count * iv + e
        last: _StepEntry = ((count, 1), (end, 1, -2 * m, 2 * count * m, pa, -1), (end, 1))
        if cruising == 0:  # end - ceil(sqrt(2 (n - k) M / P)) from the speed-up's end
            steps: _StepPlan = (up, last)
        else:
            cruise: _StepEntry = (
                (qa + 2 * piv * cruising, 2 * piv * iv),
                cruise_k,
                (qa + cruising * piv, piv),
            )
            steps = (up, cruise, last)
        plan = (t0, t0 + end, steps, _trapezoid_phases, iv, accel, first)
        return _planned(direction, count, plan)
    four_nq = 4 * count * qa
    span = math.isqrt(four_nq // pa)
    if span * span * pa != four_nq:
        span += 1
    pt2 = pa * span * span
    ell = pt2 - 2 * count * qa
    peak_u = (2 * count * count * qa, pt2)
    # Up to 2 n / T, then down: end - ceil(sqrt((n - k) L / (P n))).
    steps = (
        (peak_u, speed_up, (2 * count * qa, pa * span)),
        ((count, 1), (span, 1, -ell, count * ell, pa * count, -1), (span, 1)),
    )
    if peak_u[0] < pt2:  # step 1 is in the slow-down
        first = None
    elif first is None:  # in this speed-up, though one to the rate would not reach it
        first = t0 + math.isqrt(2 * qa // pa)
    plan = (t0, t0 + span, steps, _triangle_phases, span, accel, first)
    return _planned(direction, count, plan)


def _trapezoid_phases(t0: int, count: int | None, iv: int, accel: Fraction) -> tuple[Phase, ...]:
    """The phases of ``_from_rest``'s trapezoid (or endless cruise), exact."""
    pa, qa = accel.numerator, accel.denominator
    piv, e, m, speed_up, _, cruise_k, _ = _constants(pa, qa, iv)
    up_end_t, up_end_u = Fraction(t0 * piv + qa, piv), Fraction(qa, 2 * piv * iv)
    rate = Fraction(1, iv)
    up = Phase(Fraction(t0), ZERO, ZERO, accel, up_end_t, up_end_u, _k=_absolute(speed_up, t0))
    cruise_abs = _absolute(cruise_k, t0)
    if count is None:
        return (up, Phase(up_end_t, up_end_u, rate, ZERO, None, None, _k=cruise_abs))
    cruising = count * iv - e
    end = t0 + count * iv + e
    down_k = (end, 1, -2 * m, 2 * count * m, pa, -1)
    down_t = Fraction(t0 * piv + qa + cruising * piv, piv)
    down_u = Fraction(qa + 2 * piv * cruising, 2 * piv * iv)
    down = Phase(down_t, down_u, rate, Fraction(-pa, m), Fraction(end), Fraction(count), _k=down_k)
    if cruising == 0:
        return (up, down)
    return (up, Phase(up_end_t, up_end_u, rate, ZERO, down_t, down_u, _k=cruise_abs), down)


def _triangle_phases(t0: int, count: int | None, span: int, accel: Fraction) -> tuple[Phase, ...]:
    """The phases of ``_from_rest``'s triangle, exact."""
    assert count is not None
    pa, qa = accel.numerator, accel.denominator
    ell = pa * span * span - 2 * count * qa
    peak_t = Fraction(t0 * pa * span + 2 * count * qa, pa * span)
    peak_u = Fraction(2 * count * count * qa, pa * span * span)
    up = Phase(Fraction(t0), ZERO, ZERO, accel, peak_t, peak_u, _k=(t0, 1, 2 * qa, 0, pa, 1))
    down_v, down_acc = Fraction(2 * count, span), Fraction(-2 * count * pa, ell)
    end = t0 + span
    down_k = (end, 1, -ell, count * ell, pa * count, -1)
    down = Phase(peak_t, peak_u, down_v, down_acc, Fraction(end), Fraction(count), _k=down_k)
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
    integer = ramp_moving._slow(state, accel, interval_ns)
    if integer is not None:
        return integer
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
    if not ramp_moving.stops_within(state, count, accel):  # too fast: overshoot, come back
        over = slow_to_rest(state, accel, interval_ns)
        back = (over.count or 0) - count
        return (*runs, over, *move(over.state_at_end(), -direction, back, interval_ns, accel))
    run = ramp_moving._move(state, direction, count, interval_ns, accel)
    if run is None:
        pieces = _pieces_to_rest(state, count, accel, rate_of(interval_ns))
        run = _run(state, direction, pieces, count)
    runs.append(run)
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
    integer = ramp_moving._keep(state, direction, interval_ns, accel)
    if integer is not None:
        return (*runs, integer)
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
