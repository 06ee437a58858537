"""Ramped plans from a moving motor, in integers (part of ``halfstep.engine.ramp``).

How this works. The general planner (``ramp.move``, ``slow_to_rest``,
``keep_rate``) works in ``Fraction`` s from any exact state. The cases a
script makes most often from a moving motor are planned here instead, in
plain integers over the state's own denominators, the same design as a plan
from rest (``ramp._from_rest``; docs/ramps.md, section 6): with the state at
a whole ``t0``, ``u = U / Z``, ``v = V / W``, ``a = P / Q`` and the
interval ``I`` (so the rate is ``1 / I``),

- ``_move``: an ``H``/``D`` move that can stop on its last half-step ``n``:
  a change to the rate at A, a cruise, and the slow-down that fits to rest
  on ``n`` at the first whole ns at or after the fastest end, ``t0 + E``;
  or, with no cruise left (a triangle), up at A to the peak that fits and
  uniformly down (``_peak``).
- ``_slow``: the uniform slow-down to rest (section 8), when the motor is not
  creeping (``v`` at or above the creep cap).
- ``_keep``: a ``U``: a change to the rate at A, then the rate for ever.

Each returns the very run the ``Fraction`` planner makes (the tests compare
them phase for phase and step for step), or ``None`` for a case it leaves to
that planner (a move that must first slow down at A and then more gently,
a creep, a state at a fractional instant). The run keeps the integer step
plan, counted from ``t0`` like one from rest, and makes its ``Fraction``
phases when first read.

Pure arithmetic, integers only.
"""

from __future__ import annotations

import math
from fractions import Fraction

from halfstep.engine.ramp_phase import CREEP_GRID, Phase, State, _absolute, _int_coefficients
from halfstep.engine.ramp_run import RampRun, _planned, _StepEntry

# A phase as integers, times from t0: start (t, u, v) and acceleration as
# numerator/denominator pairs (denominators positive), then its end (t, u;
# None: a cruise without end). Its step-time integers are made from the
# first eight when first needed (ramp_run.RampRun._made).
_Bound = tuple[
    int, int, int, int, int, int, int, int, int | None, int | None, int | None, int | None
]


def _run(  # noqa: PLR0917 (the plan's parts)
    state: State,
    t0: int,
    direction: int,
    count: int | None,
    end: int | None,
    bounds: tuple[_Bound, ...],
) -> RampRun:
    """The run of ``bounds`` from ``state`` at whole ``t0`` (``end``: from t0, whole)."""
    steps: list[_StepEntry] = []
    for bound in bounds:
        te_n, te_d, ue_n, ue_d = bound[8:12]
        u_end = None if ue_n is None or ue_d is None else (ue_n, ue_d)
        t_end = None if te_n is None or te_d is None else (te_n, te_d)
        steps.append((u_end, (), t_end))  # its step-time integers: when first needed
    plan = (t0, None if end is None else t0 + end, tuple(steps), _phases, bounds, None, None)
    return _planned(direction, count, plan, state.u, state.v)


def _phases(t0: int, count: int | None, bounds: tuple[_Bound, ...], _: None) -> tuple[Phase, ...]:
    """The exact ``Fraction`` phases of an integer plan from a moving state."""
    del count
    phases = []
    for bound in bounds:
        tn, td, un, ud, vn, vd, an, ad, te_n, te_d, ue_n, ue_d = bound
        t_end = u_end = None
        if te_n is not None and te_d is not None and ue_n is not None and ue_d is not None:
            t_end, u_end = Fraction(t0 * te_d + te_n, te_d), Fraction(ue_n, ue_d)
        start = Fraction(t0 * td + tn, td)
        k = _absolute(_int_coefficients(*bound[:8]), t0)
        phase = Phase(start, Fraction(un, ud), Fraction(vn, vd), Fraction(an, ad), t_end, u_end, k)
        phases.append(phase)
    return tuple(phases)


def _parts(state: State, accel: Fraction) -> tuple[int, int, int, int, int, int, int] | None:
    """``t0, U, Z, V, W, P, Q`` of the docstring, or ``None`` at a fractional instant."""
    t = state.t
    if t.denominator != 1:
        return None
    u, v = state.u, state.v
    return (
        t.numerator,
        u.numerator,
        u.denominator,
        v.numerator,
        v.denominator,
        accel.numerator,
        accel.denominator,
    )


def _move(state: State, direction: int, n: int, iv: int, accel: Fraction) -> RampRun | None:
    """``_pieces_to_rest`` in integers: change to the rate, cruise, slow down (or ``_peak``).

    The state moves along ``direction`` and can stop within ``n``. The fastest
    end ``E`` (from t0) is ``ceil(I D + Q((W - IV)**2 + W**2) / (2 P I W**2))``
    when speeding up (or keeping the rate) fits, ``ceil(I D + Q V (2W - IV) /
    (2 P W**2))`` when slowing to it, ``D = (n Z - U) / Z`` the distance, and
    a triangle's ``ceil(-V Q / (W P) + sqrt(4 D Q / P + 2 V**2 Q**2 / (W**2
    P**2)))`` (its peak ``w``, ``w**2 = a D + v**2 / 2``); the change lasts
    ``|W - IV| Q / (I W P)``, and the slow-down ``2 E - 2 I D + s Q (W -
    IV)**2 / (I P W**2)`` (``s`` the sign of ``IV - W``). When that shape
    does not fit the end (no room for the change, no cruise left), the next
    one (``_peak``), as ``_pieces_to_rest`` tries them.
    """
    parts = _parts(state, accel)
    if parts is None:
        return None
    t0, un, z, vn, w, pa, qa = parts
    nzu = n * z - un  # D = nzu / Z
    ivv, w2 = iv * vn, w * w
    pw2 = pa * w2
    if ivv > w:  # faster than the rate: slow to it at A
        e_num = 2 * pw2 * iv * nzu + qa * vn * (2 * w - ivv) * z
        e_den = 2 * pw2 * z
    elif qa * (2 * w2 - ivv * ivv) * z <= 2 * pw2 * iv * iv * nzu:  # a trapezoid
        gap = w - ivv
        e_num = 2 * pw2 * iv * iv * nzu + qa * (gap * gap + w2) * z
        e_den = 2 * pw2 * iv * z
    else:  # a triangle: E = ceil(-V Q / (W P) + sqrt(S)), S W**2 P**2 = big / Z
        big = 4 * nzu * qa * pw2 + 2 * vn * vn * qa * qa * z
        root = math.isqrt(big // z)
        if root * root * z != big:
            root += 1
        e_num, e_den = root - vn * qa, w * pa
    end = -(-e_num // e_den)
    gap = w - ivv
    size = abs(gap)
    den = z * iv * pw2  # the times' denominator
    change = size * qa * z * w  # over den
    if end * den < change or 2 * nzu * iv * iv * pw2 < (ivv + w) * size * qa * z:
        return _peak(state, t0, direction, n, end, parts)  # the change does not fit
    sign = -1 if gap > 0 else 1
    down = 2 * end * den - 2 * iv * iv * pw2 * nzu + sign * qa * gap * gap * z  # over den
    cruise = end * den - change - down
    if cruise < 0 or down <= 0:
        return _peak(state, t0, direction, n, end, parts)
    bounds: list[_Bound] = []
    u1 = (2 * un * iv * iv * pw2 + (ivv + w) * size * qa * z, 2 * iv * iv * pw2 * z)
    if change:
        acc = pa if gap > 0 else -pa
        bounds.append((0, 1, un, z, vn, w, acc, qa, change, den, *u1))
    start = (change, den)
    u2 = (2 * n * iv * den - down, 2 * iv * den)
    if cruise:
        start = (change + cruise, den)
        bounds.append((change, den, *u1, 1, iv, 0, 1, *start, *u2))
    bounds.append((*start, *u2, 1, iv, -den, iv * down, end, 1, n, 1))
    return _run(state, t0, direction, n, end, tuple(bounds))


def _peak(  # noqa: PLR0917 (the move's parts)
    state: State,
    t0: int,
    direction: int,
    n: int,
    end: int,
    parts: tuple[int, int, int, int, int, int, int],
) -> RampRun | None:
    """``_pieces_to_rest``'s second shape: up at A to a peak, uniformly down to rest at ``E``.

    When ``2 D >= v E`` (else ``None``: the third shape, the ``Fraction``
    planner's): up for ``Q (2 D W Z - V E Z) / (Z (V Q + P E W))``, written
    with ``D Z = nzu``.
    """
    _, un, z, vn, w, pa, qa = parts
    nzu = n * z - un
    lead = 2 * nzu * w - vn * end * z
    if lead < 0:
        return None
    up_n, up_d = qa * lead, z * (vn * qa + pa * end * w)  # the speed-up's duration
    peak_n = vn * qa * up_d + pa * up_n * w  # over w qa up_d
    rest = end * up_d - up_n  # the slow-down's duration, over up_d
    bounds: list[_Bound] = []
    start = (un, z, vn, w)
    if up_n:
        u1 = (
            2 * un * w * qa * up_d * up_d
            + 2 * vn * z * qa * up_n * up_d
            + pa * up_n * up_n * z * w,
            2 * z * w * qa * up_d * up_d,
        )
        bounds.append((0, 1, un, z, vn, w, pa, qa, up_n, up_d, *u1))
        start = (*u1, peak_n, w * qa * up_d)
    bounds.append((up_n, up_d, *start, -peak_n, w * qa * rest, end, 1, n, 1))
    return _run(state, t0, direction, n, end, tuple(bounds))


def stops_within(state: State, n: int, accel: Fraction) -> bool:
    """Whether the motion can rest by ``u = n`` at A: ``n - u >= v**2 / (2 a)``."""
    u, v = state.u, state.v
    z, w = u.denominator, v.denominator
    vn = v.numerator
    return 2 * w * w * accel.numerator * (n * z - u.numerator) >= vn * vn * accel.denominator * z


def _slow(state: State, accel: Fraction, interval_ns: int | None) -> RampRun | None:
    """``slow_to_rest``'s uniform slow-down, in integers (``None``: below the cap, a creep).

    The cap is ``ramp.creep_cap``'s: ``isqrt(floor(2 a G**2)) / G`` (``G =
    10**18``), never above the rate ``1 / I``. The target is ``ceil(U / Z +
    V**2 Q / (2 W**2 P))``; over the distance ``d`` to it the slow-down lasts
    ``2 d / v`` at ``v**2 / (2 d)``.
    """
    parts = _parts(state, accel)
    if parts is None:
        return None
    t0, un, z, vn, w, pa, qa = parts
    cap_n, cap_d = math.isqrt(2 * pa * CREEP_GRID * CREEP_GRID // qa), CREEP_GRID
    if interval_ns is not None and cap_n * interval_ns > cap_d:
        cap_n, cap_d = 1, interval_ns
    if vn * cap_d < cap_n * w:
        return None
    w2p = w * w * pa
    target = -(-(2 * un * w2p + vn * vn * qa * z) // (2 * w2p * z))
    dist = target * z - un  # over z
    t_n, t_d = 2 * dist * w, z * vn
    bound = (0, 1, un, z, vn, w, -vn * vn * z, 2 * w * w * dist, t_n, t_d, target, 1)
    return _run(state, t0, state.direction, target, -(-t_n // t_d), (bound,))


def _keep(state: State, direction: int, iv: int, accel: Fraction) -> RampRun | None:
    """``keep_rate`` from a motion along ``direction``, in integers: change at A, then cruise."""
    parts = _parts(state, accel)
    if parts is None:
        return None
    t0, un, z, vn, w, pa, qa = parts
    ivv = iv * vn
    gap = w - ivv
    size = abs(gap)
    bounds: list[_Bound] = []
    if gap:
        u1 = (
            2 * un * iv * iv * w * w * pa + (ivv + w) * size * qa * z,
            2 * iv * iv * w * w * pa * z,
        )
        change = (size * qa, iv * w * pa)
        acc = pa if gap > 0 else -pa
        bounds.append((0, 1, un, z, vn, w, acc, qa, *change, *u1))
    else:
        change, u1 = (0, 1), (un, z)
    bounds.append((*change, *u1, 1, iv, 0, 1, None, None, None, None))
    return _run(state, t0, direction, None, None, tuple(bounds))
