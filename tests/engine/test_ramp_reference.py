"""Ramp step times against an independent reference (decisions.md section 8).

The reference knows only the physics and the rules, and none of
``halfstep.engine.ramp``'s code: the fastest motion that rests on half-step
n (up at A, cruise at the rate, down at A; a triangle when the rate is out
of reach), its end moved to the first whole ns at or after the exact one
and the last slow-down made uniform to rest there (the module's documented
choice for irrational ends). Each step instant is solved from the equations
of motion in ``Fraction`` and ``Decimal`` (120 digits), then floored exactly
(the square roots checked by squaring). Every sampled step must be within
1 ns of the reference; in fact they are equal.
"""

from __future__ import annotations

import math
from decimal import Decimal, localcontext
from fractions import Fraction

from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine.ramp import RampRun, accel_per_ns2, at_rest, keep_rate, move, slow_to_rest

from .ramp_cases import MS, S

E18 = 10**18


def floor_root(c: Fraction, sign: int, r: Fraction) -> int:
    """floor(c + sign * sqrt(r)), exactly: a Decimal guess, checked by squaring."""
    with localcontext() as context:
        context.prec = 120
        guess = (
            Decimal(c.numerator) / Decimal(c.denominator)
            + sign * (Decimal(r.numerator) / Decimal(r.denominator)).sqrt()
        )
    m = math.floor(guess) + 1

    def at_most(m: int) -> bool:  # m <= c + sign * sqrt(r)
        gap = m - c
        if sign > 0:
            return gap <= 0 or r >= gap * gap
        return gap <= 0 and r <= gap * gap

    while not at_most(m):
        m -= 1
    while at_most(m + 1):
        m += 1
    return m


def ceil_root(r: Fraction) -> int:
    """ceil(sqrt(r)), exactly."""
    m = floor_root(Fraction(0), 1, r)
    return m if m * m == r else m + 1


class Reference:
    """The fastest motion from rest at whole ``t0`` to rest on half-step ``n``."""

    def __init__(self, t0: int, accel_per_s2: Fraction, interval_ns: int, n: int) -> None:
        a = accel_per_s2 / E18
        vc = Fraction(1, interval_ns)
        self.t0, self.a, self.vc, self.n = t0, a, vc, n
        if vc * vc / a >= n:  # the rate is out of reach: 2 sqrt(n / a)
            self.T = ceil_root(4 * n / a)
        else:  # up, cruise, down: n / vc + vc / a
            exact = n / vc + vc / a
            self.T = math.ceil(exact)
        T = self.T
        up, down = vc / a, 2 * (T - n / vc) - vc / a
        if T - up - down >= 0 and down > 0:  # a trapezoid, its slow-down stretched
            self.peak, self.up, self.cruise, self.down = vc, up, T - up - down, down
        else:  # a triangle: up at A to w, uniformly down to rest at T (n = w T / 2)
            w = Fraction(2 * n, T)
            assert w <= vc
            self.peak, self.up, self.cruise = w, w / a, Fraction(0)
            self.down = T - self.up

    def step(self, k: int) -> int:
        a, w = self.a, self.peak
        u_up = a * self.up * self.up / 2
        if k <= u_up:  # a t**2 / 2 = k
            return self.t0 + floor_root(Fraction(0), 1, 2 * k / a)
        if k <= u_up + w * self.cruise:
            return self.t0 + math.floor(self.up + (k - u_up) / w)
        d = w / self.down  # n - d s**2 / 2 = k, s before the end
        return self.t0 + floor_root(Fraction(self.T), -1, 2 * (self.n - k) / d)

    def samples(self, many: int = 12) -> list[int]:
        """Steps to check: the ends, around each phase's end, and a spread."""
        n, u_up = self.n, self.a * self.up * self.up / 2
        u_cruise = u_up + self.peak * self.cruise
        ks = {1, 2, 3, n - 2, n - 1, n}
        for edge in (math.floor(u_up), math.floor(u_cruise)):
            ks |= {edge - 1, edge, edge + 1, edge + 2}
        ks |= {1 + i * (n - 1) // many for i in range(many + 1)}
        return sorted(k for k in ks if 1 <= k <= n)


accels_per_s2 = st.one_of(
    st.integers(1, 2_000_000).map(Fraction),
    st.decimals(min_value=Decimal("0.5"), max_value=Decimal(100_000), places=3).map(Fraction),
)
intervals_ns = st.integers(min_value=2_000, max_value=50 * MS)


@settings(max_examples=120, deadline=None)
@given(
    accel=accels_per_s2,
    interval=intervals_ns,
    count=st.integers(1, 3_000),
    t0=st.integers(0, 10 * S),
    direction=st.sampled_from([1, -1]),
)
def test_every_step_of_short_moves_is_the_reference_s(
    *, accel: Fraction, interval: int, count: int, t0: int, direction: int
) -> None:
    reference = Reference(t0, accel, interval, count)
    (run,) = move(at_rest(t0, direction), direction, count, interval, accel_per_ns2(accel))
    ks = range(1, count + 1) if count <= 400 else reference.samples(60)
    for k in ks:
        assert abs(run.time_of_step(k) - reference.step(k)) <= 1, k
        assert run.time_of_step(k) == reference.step(k), k
    assert run.end_ns == t0 + reference.T == run.last_step_ns


@settings(max_examples=120, deadline=None)
@given(
    accel=accels_per_s2,
    interval=intervals_ns,
    count=st.one_of(st.integers(1, 10**6), st.integers(10**6, 10**15)),
)
def test_long_moves_sampled_are_the_reference_s(accel: Fraction, interval: int, count: int) -> None:
    reference = Reference(0, accel, interval, count)
    (run,) = move(at_rest(0), 1, count, interval, accel_per_ns2(accel))
    for k in reference.samples():
        assert run.time_of_step(k) == reference.step(k), k
        assert run.steps_by(reference.step(k)) >= k > run.steps_by(reference.step(k) - 1)


@settings(max_examples=60, deadline=None)
@given(
    accel=accels_per_s2,
    first=intervals_ns,
    second=intervals_ns,
    cut_after=st.integers(0, 20 * S),
)
def test_a_change_of_rate_from_a_cruise_is_the_reference_s(
    accel: Fraction, first: int, second: int, cut_after: int
) -> None:
    """Same direction: from the rate it has, at +-A to the new one, no stop."""
    a = accel_per_ns2(accel)
    (old,) = keep_rate(at_rest(0), 1, first, a)
    t_c = math.ceil(Fraction(first * E18, accel * first * first)) + cut_after  # in the cruise
    kept, state = old.cut(t_c)
    assert state.v == Fraction(1, first)
    (new,) = keep_rate(state, 1, second, a)
    v1, v2, u = Fraction(1, first), Fraction(1, second), state.u
    change = abs(v2 - v1) / a
    for k in range(1, 80):
        if v1 == v2:
            expected = math.floor(t_c + (k - u) / v1)
        else:
            acc = a if v2 > v1 else -a
            u_change = u + v1 * change + acc * change * change / 2
            if k <= u_change:  # u + v1 s + acc s**2 / 2 = k
                sign = 1 if acc > 0 else -1
                r = (v1 * v1 + 2 * acc * (k - u)) / (a * a)
                expected = floor_root(t_c - v1 / acc, sign, r)
            else:
                expected = math.floor(t_c + change + (k - u_change) / v2)
        assert new.time_of_step(k) == expected, k
        assert new.speed_at(new.time_of_step(k)) > 0  # never stopped
    assert kept == old.steps_by(t_c)


def creep_reference(
    t_c: int, u: Fraction, v: Fraction, a: Fraction, target: int, *, rate: Fraction | None
) -> tuple[Fraction, list[int]] | None:
    """The creep of docs/ramps.md from (t_c, u, v) to rest on ``target``: rest instant, step times.

    ``None`` when the rule is the uniform slow-down (v at or above the cap,
    or nothing to gain by speeding up). The cap is sqrt(2a) floored onto a
    1e-18 half-step/ns grid, and the rate if that is lower. Up at A to the
    peak, then uniformly down to rest on the target; the peak is the cap, or
    (when the cap is above the fastest peak sqrt(a d + v**2 / 2)) that of the
    fastest motion whose end is moved to the next whole ns.
    """
    grid = 10**18
    cap = Fraction(floor_root(Fraction(0), 1, 2 * a * grid * grid), grid)
    if rate is not None and rate < cap:
        cap = rate
    if v >= cap:
        return None
    d = target - u
    fastest_sq = a * d + v * v / 2
    if cap * cap <= fastest_sq:
        peak, up = cap, (cap - v) / a
        down = (d - (cap * cap - v * v) / (2 * a)) * 2 / cap
        rest = t_c + up + down
    else:  # exact end t_c + (2 w - v) / a, moved to the next whole ns
        c, r = Fraction(t_c) - v / a, 4 * fastest_sq / (a * a)
        floored = floor_root(c, 1, r)
        end = floored if (floored - c) ** 2 == r else floored + 1
        span = end - t_c
        # d = (v + w) up / 2 + w (span - up) / 2 with w = v + a up: linear in up
        up = (2 * d - v * span) / (v + a * span)
        if up <= 0:
            return None
        peak, rest = v + a * up, Fraction(end)
    b = peak / (rest - t_c - up)  # the uniform slow-down
    u_up = u + v * up + a * up * up / 2
    times = []
    for k in range(1, target + 1):
        if k <= u_up:  # u + v s + a s**2 / 2 = k
            times.append(floor_root(t_c - v / a, 1, (v * v + 2 * a * (k - u)) / (a * a)))
        else:  # target - b (rest - t)**2 / 2 = k
            times.append(floor_root(rest, -1, 2 * (target - k) / b))
    return rest, times


@settings(max_examples=80, deadline=None)
@given(
    accel=accels_per_s2,
    interval=intervals_ns,
    count=st.integers(1, 5_000),
    cut=st.one_of(
        st.fractions(min_value=0, max_value=1),
        st.integers(0, 10**6).map(lambda n: Fraction(n, 10**9)),  # just after the start
        st.integers(0, 10**6).map(lambda n: 1 - Fraction(n, 10**9)),  # just before the end
    ),
    with_rate=st.booleans(),
)
def test_a_slow_down_from_any_instant_is_the_reference_s(
    accel: Fraction, interval: int, count: int, cut: Fraction, with_rate: bool
) -> None:
    """Rest on the first whole half-step at or beyond x + v**2 / 2A: uniformly, or a creep."""
    a = accel_per_ns2(accel)
    (run,) = move(at_rest(0), 1, count, interval, a)
    assert run.end_ns is not None
    t_c = math.floor(cut * run.end_ns)
    _, state = run.cut(t_c)
    stop = slow_to_rest(state, a, interval) if with_rate else slow_to_rest(state, a)
    if state.v == 0:
        assert stop.count == 0
        return
    u, v = state.u, state.v
    target = math.ceil(u + v * v / (2 * a))
    assert stop.count == target
    creep = creep_reference(t_c, u, v, a, target, rate=Fraction(1, interval) if with_rate else None)
    if creep is not None:
        rest, times = creep
        assert stop.rest_at == rest
        assert [stop.time_of_step(k) for k in range(1, target + 1)] == times
        return
    d = v * v / (2 * (target - u))
    assert stop.rest_at == t_c + 2 * (target - u) / v
    for k in range(1, min(target, 200) + 1):  # u + v s - d s**2 / 2 = k
        expected = floor_root(t_c + v / d, -1, (v * v - 2 * d * (k - u)) / (d * d))
        assert stop.time_of_step(k) == expected, k


def test_the_creep_of_a_cut_1_us_after_a_start_is_the_reference_s() -> None:
    """docs/ramps.md's example: A = 2000, cut 1 us after a start: at rest on 1 at 44.72 ms."""
    a = accel_per_ns2(Fraction(2000))
    (run,) = move(at_rest(0), 1, 10, MS, a)
    _, state = run.cut(1_000)
    creep = creep_reference(1_000, state.u, state.v, a, 1, rate=None)
    assert creep is not None
    assert creep == (Fraction(44_721_360), [44_721_360])
    stop = slow_to_rest(state, a)
    assert (stop.rest_at, stop.time_of_step(1)) == (creep[0], creep[1][0])


def check_sampled(run: RampRun, reference: Reference) -> None:
    for k in reference.samples():
        assert run.time_of_step(k) == reference.step(k)


def test_a_ten_step_and_a_10_to_the_9_step_move_are_the_same_description() -> None:
    a = Fraction(2000)
    short = move(at_rest(0), 1, 10, MS, accel_per_ns2(a))
    long = move(at_rest(0), 1, 10**9, MS, accel_per_ns2(a))
    huge = move(at_rest(0), 1, 10**18, MS, accel_per_ns2(a))  # a loop would never end
    assert len(short[0].phases) == 2 and len(long[0].phases) == len(huge[0].phases) == 3
    check_sampled(long[0], Reference(0, a, MS, 10**9))
    check_sampled(huge[0], Reference(0, a, MS, 10**18))
    assert huge[0].time_of_step(10**18) == 10**18 * MS + S // 2  # n / rate + rate / A
