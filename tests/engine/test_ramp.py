"""Ramped motion (halfstep.engine.ramp): exact step times, in integers.

Worked cases are computed by hand here (docs/protocol.md, "Ramps"); the
properties check every run against a reference that knows only the
continuous motion: the k-th step is the last whole ns at which the motion has
not passed half-step k (found by bisection over exact ``Fraction`` positions,
with none of the module's integer formulas), and against the rules of
decisions.md section 8 (acceleration at most A, speed at most the rate, rest
on a whole half-step).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
import pickle
from decimal import Decimal
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine.ramp import (
    Phase,
    RampRun,
    State,
    accel_per_ns2,
    at_rest,
    keep_rate,
    move,
    slow_to_rest,
    timed,
    to_zero,
)

from .ramp_cases import MS, S, accels, check_physics, intervals, states

A1000 = accel_per_ns2(1000)


def rest_formula(t0: int, k: int, accel: Fraction) -> int:
    """Section 8, literally: from rest at t0, step k at t0 + isqrt(floor(2 k 1e18 / A))."""
    a_per_s2 = accel * 10**18
    return t0 + math.isqrt(math.floor(2 * k * 10**18 / a_per_s2))


def reference_step(run: RampRun, k: int) -> int:
    """floor(instant the motion reaches k): the last whole ns with position <= k."""
    rest = run.rest_at
    low = math.floor(run.t0)
    high = math.ceil(rest) if rest is not None else low + 1
    while rest is None and run.position_at(high) <= k:
        high = low + 2 * (high - low)
    if k == run.count and rest is not None:
        return math.floor(rest)
    while low < high:  # position(low) <= k < position(high + 1)
        middle = (low + high + 1) // 2
        if run.position_at(middle) <= k:
            low = middle
        else:
            high = middle - 1
    return low


# ------------------------------------------------------------ worked cases


def test_from_rest_the_first_steps_are_the_isqrt_formula() -> None:
    (run,) = move(at_rest(0), 1, 2000, 1 * MS, A1000)
    assert [run.time_of_step(k) for k in range(1, 6)] == [
        math.isqrt(2 * 10**15),  # 44_721_359: sqrt(2 / 1000) s
        math.isqrt(4 * 10**15),
        math.isqrt(6 * 10**15),
        math.isqrt(8 * 10**15),
        100_000_000,  # sqrt(10 / 1000) = 0.1 s exactly
    ]
    assert run.time_of_step(1) == 44_721_359


def test_a_decimal_accel_is_exact_and_t0_shifts_every_step() -> None:
    accel = accel_per_ns2(Decimal("1234.5"))
    (run,) = move(at_rest(7), -1, 100, 2 * MS, accel)
    for k in (1, 2, 3, 50):
        # 2 k 1e18 / 1234.5 = 4 k 1e18 / 2469
        assert run.time_of_step(k) == 7 + math.isqrt(4 * k * 10**18 // 2469)
    assert run.direction == -1


def test_a_trapezoid_speeds_up_cruises_and_stops_on_its_last_step() -> None:
    # A = 1000/s^2 to 1000/s: 1 s and 500 half-steps up, the same down.
    (run,) = move(at_rest(0), 1, 2000, 1 * MS, A1000)
    assert run.time_of_step(500) == 1 * S  # reaches the rate at 1 s
    assert run.time_of_step(501) == 1 * S + 1 * MS  # then one per interval
    assert run.time_of_step(1500) == 2 * S
    # slowing down: step 2000 - j is sqrt(2 j / 1000) s before the end
    assert run.time_of_step(1999) == 3 * S - math.isqrt(2 * 10**15) - 1  # floor of 3 s - 44.72.. ms
    assert run.time_of_step(2000) == 3 * S
    assert run.end_ns == 3 * S == run.last_step_ns
    assert [p.acc * 10**18 for p in run.phases] == [1000, 0, -1000]


def test_a_triangle_with_an_irrational_peak_rests_on_the_next_whole_ns() -> None:
    # 3 half-steps at A = 1000: the fastest motion ends at 2 sqrt(3 / 1000) s
    # = 109_544_511.5 ns, irrational; it rests at 109_544_512 instead.
    (run,) = move(at_rest(0), 1, 3, 1 * MS, A1000)
    end = 109_544_512
    assert (end - 1) ** 2 < 4 * 3 * 10**18 // 1000 <= end**2
    assert run.end_ns == end == run.last_step_ns
    up, down = run.phases
    # Speeding up at A from rest for tau1, then uniformly down to rest at T:
    # the peak speed is 2 n / T (the area of the triangle), tau1 = peak / A.
    peak = Fraction(2 * 3, end)
    tau1 = peak / A1000
    assert up.acc == A1000 and up.t_end == tau1
    assert down.acc == -peak / (end - tau1)
    assert 0 < -down.acc < A1000  # a hair gentler than A
    assert run.time_of_step(1) == 44_721_359  # the from-rest formula still holds
    # step 2 falls in the speed-up (tau1's position is 3 tau1 / T > 1.5... check)
    position_at_peak = A1000 * tau1 * tau1 / 2
    assert 1 < position_at_peak < 2
    # so step 2 is on the way down: T - sqrt(2 (3 - 2) / a')
    a_down = -down.acc
    exact_sq = 2 / a_down  # (T - t2)**2
    t2 = run.time_of_step(2)
    assert (end - t2 - 1) ** 2 < exact_sq <= (end - t2) ** 2


def test_a_cut_turns_into_a_slow_down_to_the_next_whole_step() -> None:
    (run,) = move(at_rest(0), 1, 2000, 1 * MS, A1000)
    # At 0.55 s: position 1000 * 0.55**2 / 2 = 151.25, speed 550/s; step 151
    # was at sqrt(0.302) s = 0.5495 s, 152 comes at 0.5514 s.
    kept, state = run.cut(550 * MS)
    assert kept == 151
    assert state == State(Fraction(550 * MS), 1, Fraction(1, 4), Fraction(550, S))
    stop = slow_to_rest(state, A1000)
    # 151.25 + 550**2 / 2000 = 302.5: rests on 303, i.e. 152 steps after the cut,
    # slowing at 550**2 / (2 * 151.75) = 996.7.. /s^2 for 2 * 151.75 / 550 s.
    assert stop.count == 303 - 151
    assert stop.phases[0].acc * 10**18 == Fraction(-(550**2), 2 * Fraction(15175, 100))
    assert stop.rest_at == 550 * MS + Fraction(2 * Fraction(15175, 100), 550) * S
    assert stop.end_ns == 1_101_818_182  # 1.10181818.. s, the next whole ns
    assert stop.time_of_step(1) > run.time_of_step(151)
    assert stop.time_of_step(1) >= 550 * MS


def test_too_fast_to_stop_within_it_overshoots_and_comes_back() -> None:
    (cruise,) = keep_rate(at_rest(0), 1, 1 * MS, A1000)
    kept, state = cruise.cut(2 * S)  # at the rate since 1 s
    assert kept == 1500 and state.v == Fraction(1, MS) and state.u == 0
    over, back = move(state, 1, 10, 1 * MS, A1000)
    # 500 half-steps to stop at A (1 s), then 490 back: 2 sqrt(0.49) = 1.4 s.
    assert (over.direction, over.count, over.end_ns) == (1, 500, 3 * S)
    assert (back.direction, back.count, back.end_ns) == (-1, 490, 4_400 * MS)
    assert back.time_of_step(1) == 3 * S + 44_721_359
    assert over.count - back.count == 10


def test_the_same_direction_changes_speed_without_a_stop() -> None:
    (cruise,) = keep_rate(at_rest(0), 1, 1 * MS, A1000)
    _, state = cruise.cut(2 * S)
    (slower,) = keep_rate(state, 1, 2 * MS, A1000)  # to 500/s at A: 0.5 s
    assert [p.acc * 10**18 for p in slower.phases] == [-1000, 0]
    assert slower.phases[1].t_start == 2_500 * MS
    assert slower.count is None and slower.end_ns is None
    # no stop: the speed never reaches 0
    assert min(p.v_start for p in slower.phases) == Fraction(1, 2 * MS)


def test_the_other_direction_slows_to_rest_first() -> None:
    (cruise,) = keep_rate(at_rest(0), 1, 1 * MS, A1000)
    _, state = cruise.cut(2 * S)
    stop, back = move(state, -1, 10, 1 * MS, A1000)
    assert (stop.direction, stop.count, stop.end_ns) == (1, 500, 3 * S)
    assert back.direction == -1 and back.count == 10 and back.t0 == 3 * S
    assert back.time_of_step(1) == rest_formula(3 * S, 1, A1000)


def test_s_makes_the_steps_of_the_fastest_motion_at_rest_by_its_end() -> None:
    # 1.5 s at A = 1000 to 1000/s: up 0.75 s to 750/s and down 0.75 s covers
    # 750 * 1.5 / 2 = 562.5 half-steps: 562 of them.
    (run,) = timed(at_rest(0), 1, 1_500 * MS, 1 * MS, A1000)
    assert run.count == 562
    assert run.end_ns is not None and run.end_ns <= 1_500 * MS
    (longer,) = move(at_rest(0), 1, 563, 1 * MS, A1000)
    assert longer.end_ns is not None and longer.end_ns > 1_500 * MS


def test_a_zero_move_at_rest_makes_no_step_and_ends_at_once() -> None:
    (run,) = move(at_rest(5), 1, 0, 1 * MS, A1000)
    assert (run.count, run.end_ns, run.steps_by(10**12), run.last_step_ns) == (0, 5, 0, None)


def test_bad_values_are_refused_with_their_name() -> None:
    with pytest.raises(ValueError, match="accel must be positive"):
        accel_per_ns2(0)
    with pytest.raises(ValueError, match="interval_ns"):
        move(at_rest(0), 1, 5, 0, A1000)
    with pytest.raises(ValueError, match="count"):
        move(at_rest(0), 1, -1, MS, A1000)
    with pytest.raises(ValueError, match="not a motion state"):
        State(Fraction(0), 1, Fraction(1, 2), Fraction(0))
    (run,) = move(at_rest(0), 1, 5, MS, A1000)
    with pytest.raises(ValueError, match="step 6"):
        run.time_of_step(6)


# ---------------------------------------------------------- no loops over steps


def test_a_huge_move_is_a_description_built_and_queried_in_o1() -> None:
    (run,) = move(at_rest(0), 1, 10**12, 1 * MS, A1000)
    last = run.time_of_step(10**12)
    due = run.steps_by(last - 1)
    middle = run.time_of_step(5 * 10**11)
    assert len(run.phases) == 3
    # 500 up (1 s), 10**12 - 1000 cruising at 1 ms, 500 down (1 s)
    assert last == run.end_ns == 2 * S + (10**12 - 1000) * MS
    assert due == 10**12 - 1
    assert middle == 1 * S + (5 * 10**11 - 500) * MS


# ----------------------------------------------------------------- properties


def check_run(run: RampRun, accel: Fraction, interval: int, sample: int = 25) -> None:
    check_physics(run, accel, Fraction(1, interval))
    count = run.count if run.count is not None else 300
    ks = (
        range(1, count + 1)
        if count <= sample
        else sorted({1, 2, count, *range(1, count, count // sample)})
    )
    times = [run.time_of_step(k) for k in ks]
    for k, t in zip(ks, times, strict=True):
        assert t == reference_step(run, k), k
        assert run.steps_by(t) >= k > run.steps_by(t - 1)
    assert times == sorted(times)
    if run.v0 <= Fraction(1, interval) and count <= sample:
        gaps = [b - a for a, b in itertools.pairwise(times)]
        assert all(gap >= interval for gap in gaps), "never faster than the rate"
    if run.count and run.rest_at is not None:
        assert run.last_step_ns == math.floor(run.rest_at)
        assert run.steps_by(math.floor(run.rest_at)) == run.count


@settings(max_examples=60, deadline=None)
@given(start=states(), direction=st.sampled_from([1, -1]), count=st.integers(0, 700))
def test_h_moves_make_exactly_their_steps_and_rest_on_the_last(
    start: tuple[State, Fraction, int], direction: int, count: int
) -> None:
    state, accel, interval = start
    runs = move(state, direction, count, interval, accel)
    previous_end = state.t
    for run in runs:
        assert run.t0 >= previous_end
        check_run(run, accel, interval)
        assert run.end_ns is not None
        previous_end = Fraction(run.end_ns)
    moving_other_way = not state.at_rest and state.direction != direction
    net = sum(r.direction * (r.count or 0) for r in runs[1 if moving_other_way else 0 :])
    assert net == direction * count
    last = runs[-1]
    if last.count:  # rests on the last step, on a whole ns when it could choose
        assert last.end_ns == last.last_step_ns or last.phases[-1].acc == -accel


@settings(max_examples=40, deadline=None)
@given(start=states())
def test_a_slow_down_rests_on_the_first_whole_step_past_its_stopping_point(
    start: tuple[State, Fraction, int],
) -> None:
    state, accel, interval = start
    run = slow_to_rest(state, accel)
    target = state.u + state.v * state.v / (2 * accel)
    assert run.count == (0 if state.at_rest else math.ceil(target))
    assert state.at_rest or (run.count is not None and run.count - 1 < target <= run.count)
    if not state.at_rest and state.v * state.v >= 2 * accel:
        (phase,) = run.phases
        assert -accel <= phase.acc < 0  # uniform, at most A
    elif not state.at_rest:  # slower than one half-step from rest reaches: a creep
        assert [p.acc > 0 for p in run.phases] in ([True, False], [False])
        assert -accel <= run.phases[-1].acc < 0
        assert all(p.v_start * p.v_start <= 2 * accel for p in run.phases)
    check_run(run, accel, interval)
    if run.count:
        assert run.time_of_step(1) >= math.floor(state.t)


@settings(max_examples=40, deadline=None)
@given(start=states(), cut_at=st.integers(0, 4 * S), direction=st.sampled_from([1, -1]))
def test_a_cut_keeps_the_steps_due_and_the_exact_state(
    start: tuple[State, Fraction, int], cut_at: int, direction: int
) -> None:
    state, accel, interval = start
    run = move(state, direction, 300, interval, accel)[-1]
    t = math.ceil(run.t0) + cut_at
    kept, after = run.cut(t)
    assert kept == run.steps_by(t)
    assert after.u + kept == run.position_at(t)
    assert after.v == run.speed_at(t)
    assert -1 < after.u < 1
    tail = slow_to_rest(after, accel)
    if tail.count:
        first = tail.time_of_step(1)
        assert first >= t
        assert kept == 0 or first >= run.time_of_step(kept)


@settings(max_examples=30, deadline=None)
@given(
    accel=accels,
    interval=intervals,
    duration=st.integers(0, 3 * S),
)
def test_s_from_rest_is_the_most_steps_that_fit_its_time(
    accel: Fraction, interval: int, duration: int
) -> None:
    a = accel_per_ns2(accel)
    (run,) = timed(at_rest(0), 1, duration, interval, a)
    assert run.end_ns is not None and run.end_ns <= duration
    (more,) = move(at_rest(0), 1, (run.count or 0) + 1, interval, a)
    assert more.end_ns is not None and more.end_ns > duration


@settings(max_examples=30, deadline=None)
@given(accel=accels, interval=intervals, count=st.integers(1, 5000))
def test_from_rest_follows_the_section_8_formula_until_the_rate(
    accel: Fraction, interval: int, count: int
) -> None:
    a = accel_per_ns2(accel)
    (run,) = move(at_rest(1000), 1, count, interval, a)
    up = run.phases[0]
    assert up.acc == a and up.u_end is not None
    for k in range(1, min(math.floor(up.u_end), 50) + 1):
        assert run.time_of_step(k) == rest_formula(1000, k, a)
    # the fastest: it ends within a whole ns of the exact fastest motion
    assert run.end_ns is not None
    rate = Fraction(1, interval)
    if rate * rate / a >= count:  # a triangle: 2 sqrt(n / a)
        exact_sq = 4 * count / a
        span = run.end_ns - 1000
        assert (span - 1) ** 2 < exact_sq <= span**2


# ------------------------------------------- issue 21's example, and the rules


def test_issue_21_example_up_cruise_down_and_a_stop_all_at_one_second() -> None:
    """accel = 2000, C!W!0,R,H,2000,1: 1000/s after 0.5 s and 250 steps, rest on 2000 at 2.5 s."""
    a = accel_per_ns2(2000)
    (run,) = move(at_rest(0), 1, 2000, 1 * MS, a)
    assert run.time_of_step(250) == 500 * MS and run.speed_at(500 * MS) == Fraction(1, MS)
    assert [run.time_of_step(k) for k in (251, 1750)] == [501 * MS, 2000 * MS]
    assert (run.last_step_ns, run.end_ns, run.steps_by(2500 * MS - 1)) == (2500 * MS,) * 2 + (1999,)
    # STOP ALL at 1.0 s: at 750 and 1000/s, it rests on 1000 at 1.5 s, slowing at A.
    kept, state = run.cut(1 * S)
    assert (kept, state.u, state.v) == (750, 0, Fraction(1, MS))
    stop = slow_to_rest(state, a)
    assert (stop.count, stop.end_ns, stop.phases[0].acc) == (250, 1500 * MS, -a)
    assert stop.time_of_step(250) == 1500 * MS
    # 249 before the rest: 1.5 s - sqrt(2 * 249 / 2000) s, irrational, floored
    assert stop.time_of_step(1) == 1500 * MS - math.isqrt(249 * 10**15) - 1


def test_a_faster_move_the_same_way_speeds_up_from_the_current_speed() -> None:
    a = accel_per_ns2(2000)
    (cruise,) = keep_rate(at_rest(0), 1, 2 * MS, a)  # 500/s from 0.25 s
    _, state = cruise.cut(1 * S)
    (faster,) = move(state, 1, 1000, 1 * MS, a)  # no stop: on to 1000/s at A
    assert faster.v0 == Fraction(1, 2 * MS) and faster.t0 == 1 * S
    assert [p.acc for p in faster.phases[:2]] == [a, 0]
    assert faster.phases[1].v_start == Fraction(1, MS)
    assert faster.phases[1].t_start == 1 * S + 250 * MS  # (1000 - 500) / 2000 s
    assert faster.count == 1000 and faster.speed_at(faster.phases[1].t_start) == Fraction(1, MS)
    (slower,) = move(state, 1, 1000, 4 * MS, a)  # down to 250/s at A, no stop
    assert slower.phases[0].acc == -a and slower.phases[1].v_start == Fraction(1, 4 * MS)


def test_s_from_a_moving_motor_ends_at_rest_within_its_time() -> None:
    a = accel_per_ns2(2000)
    (cruise,) = keep_rate(at_rest(0), 1, 1 * MS, a)
    _, state = cruise.cut(1 * S)
    (run,) = timed(state, 1, 1 * S, 1 * MS, a)  # cruise 0.5 s, stop 0.5 s: 750 steps
    assert (run.count, run.end_ns) == (750, 2 * S)
    (short,) = timed(state, 1, 100 * MS, 1 * MS, a)  # cannot stop by then: slows to rest
    assert (short.count, short.end_ns) == (250, 1500 * MS)


def test_i_goes_back_to_zero_whichever_way_the_motor_moves() -> None:
    a = accel_per_ns2(2000)
    (run,) = move(at_rest(0), 1, 2000, 1 * MS, a)
    _, state = run.cut(1 * S)  # counter 750, moving up at 1000/s
    away = to_zero(state, 750, 1 * MS, a)  # slow to rest on 1000, then 1000 back
    assert [(r.direction, r.count) for r in away] == [(1, 250), (-1, 1000)]
    assert away[1].t0 == 1500 * MS and away[1].end_ns == 3 * S  # 0.5 s up, 0.5 s cruise, 0.5 s down
    toward = to_zero(state, -100, 1 * MS, a)  # 100 to go, 250 to stop: over, back
    assert [(r.direction, r.count) for r in toward] == [(1, 250), (-1, 150)]
    assert to_zero(at_rest(7), 0, 1 * MS, a)[0].count == 0
    (home,) = to_zero(at_rest(0), -3, 1 * MS, a)
    assert (home.direction, home.count) == (1, 3)
    on_zero = to_zero(state, 0, 1 * MS, a)
    assert [(r.direction, r.count) for r in on_zero] == [(1, 250), (-1, 250)]


def test_a_long_chain_of_replacements_during_slow_downs_stays_small() -> None:
    """Each re-plan from a gentle slow-down doubled the digits; settled states bound them."""
    a = accel_per_ns2(2000)
    state = at_rest(0)
    made = 0
    for i in range(60):
        run = move(state, 1, 5 + i % 30, 1 * MS, a)[-1]
        assert run.end_ns is not None
        kept, state = run.cut(run.end_ns - 7 * MS - i)  # during its last slow-down
        made += kept
        assert state.u.denominator < 1 << 600 and state.v.denominator < 1 << 600
        assert -1 < state.u < 1 and state.v > 0
    assert made > 60 * 5 - 60


def test_a_cut_just_after_a_start_creeps_to_the_next_half_step_in_milliseconds() -> None:
    """The creep rule (docs/ramps.md): slower than one half-step from rest reaches, it moves at A.

    Cut 1 us after a start at A = 2000, the motor is at 1e-9 half-step at
    0.002 half-steps/s. Slowing uniformly to half-step 1 would take 2 / v,
    999.999999 s; it creeps instead: up at A, then down to rest on half-step 1
    at the end of the fastest such motion, stretched to the next whole ns, as
    if the move had been one half-step long (2 sqrt(1 / 2000) s = 44.72 ms).
    """
    a = accel_per_ns2(2000)
    (run,) = move(at_rest(0), 1, 100, 1 * MS, a)
    kept, state = run.cut(1_000)
    assert (kept, state.u, state.v) == (0, Fraction(1, 10**9), Fraction(2, 10**12))
    uniform_ns = 2 * (1 - state.u) / state.v  # what the literal reading gave
    assert uniform_ns == 999_999_999_000
    stop = slow_to_rest(state, a)
    assert stop.count == 1 and len(stop.phases) == 2
    up, down = stop.phases
    assert up.acc == a and -a <= down.acc < 0  # up at A, down a hair gentler than A
    # The exact end is 1000 + (2 w - v) / a with w**2 = a (1 - u) + v**2 / 2: 44_721_359.55.. ns
    w_sq = a * (1 - state.u) + state.v**2 / 2
    exact_end_sq = (2 / a) ** 2 * w_sq  # (end - 1000 + v / a)**2
    end = stop.end_ns
    assert end == 44_721_360
    shifted = end - 1000 + state.v / a
    assert (shifted - 1) ** 2 < exact_end_sq <= shifted**2
    assert stop.last_step_ns == stop.time_of_step(1) == end  # the step, when it rests on it
    # Never faster than the instruction's rate when one is given: a 20/s rate caps it.
    slow = slow_to_rest(state, a, 50 * MS)
    assert slow.phases[0].t_end is not None
    assert slow.speed_at(slow.phases[0].t_end) == Fraction(1, 50 * MS)
    # up (20/s - v) / A = 9_999_000 ns over 0.1 - 1e-9 half-step, then 0.9 uniformly down in
    # 2 * 0.9 / 20 s = 90 ms: at rest at 0.1 s exactly
    assert slow.phases[0].t_end == 1000 + 9_999_000
    assert slow.count == 1 and slow.end_ns == 100 * MS


def test_the_creep_joins_the_uniform_slow_down_at_its_boundary() -> None:
    """At the cap (sqrt(2A), floored) the creep has nothing to speed up: the uniform rule."""
    a = accel_per_ns2(2000)
    cap = Fraction(63_245_553_203, 10**18)  # sqrt(4000) / 1e9 = 6.3245553203..e-8, floored
    for u in (Fraction(0), Fraction(1, 2), Fraction(-1, 3)):
        at_cap = slow_to_rest(State(Fraction(0), 1, u, cap), a)
        assert len(at_cap.phases) == 1  # uniform
        below = slow_to_rest(State(Fraction(0), 1, u, cap - Fraction(1, 10**18)), a)
        assert below.count == at_cap.count
        assert below.rest_at is not None and at_cap.rest_at is not None
        assert abs(below.rest_at - at_cap.rest_at) < 1  # within a ns of each other
        slower = slow_to_rest(State(Fraction(0), 1, u, cap * 9 / 10), a)
        assert [p.acc > 0 for p in slower.phases] == [True, False]  # a creep: up, then down
        assert slower.rest_at is not None and slower.rest_at < 2 * at_cap.rest_at


@settings(max_examples=40, deadline=None)
@given(start=states(), counter=st.integers(-600, 600))
def test_i_from_any_state_ends_at_rest_on_counter_0(
    start: tuple[State, Fraction, int], counter: int
) -> None:
    state, accel, interval = start
    runs = to_zero(state, counter, interval, accel)
    for run in runs:
        check_physics(run, accel, Fraction(1, interval))
    assert counter + sum(r.direction * (r.count or 0) for r in runs) == 0
    assert runs[-1].end_ns is not None and runs[-1].state_at_end().at_rest
    for before, after in itertools.pairwise(runs):
        assert before.end_ns is not None and after.t0 >= before.end_ns


@settings(max_examples=40, deadline=None)
@given(
    accel=accels,
    interval=intervals,
    count=st.one_of(st.none(), st.integers(1, 5000), st.integers(10**6, 10**15)),
    t0=st.integers(0, 10**9),
)
def test_the_integer_plan_from_rest_is_its_exact_phases(
    accel: Fraction, interval: int, count: int | None, t0: int
) -> None:
    """A plan from rest is made in integers; its phases, rebuilt from their values, agree."""
    a = accel_per_ns2(accel)
    (run,) = (
        keep_rate(at_rest(t0), 1, interval, a)
        if count is None
        else move(at_rest(t0), 1, count, interval, a)
    )
    rebuilt = tuple(
        Phase(p.t_start, p.u_start, p.v_start, p.acc, p.t_end, p.u_end) for p in run.phases
    )
    same = RampRun(run.direction, run.t0, run.u0, run.v0, rebuilt, run.count)
    assert same == run and hash(same) == hash(run) and repr(same) == repr(run)
    check_physics(run, a, Fraction(1, interval))
    last = count if count is not None else 10**6
    for k in sorted(k for k in {1, 2, last // 3, last // 2, last - 1, last} if 1 <= k <= last):
        assert same.time_of_step(k) == run.time_of_step(k), k
        assert same.phase_of_step(k) == run.phase_of_step(k)
        t = run.time_of_step(k)
        for instant in (t - 1, t, t + 1):
            assert run.steps_by(instant) == same.steps_by(instant), instant
    for phase in run.phases:  # around each boundary, and before the start
        for edge in (phase.t_start, phase.t_end):
            if edge is not None:
                for instant in (math.floor(edge) - 1, math.floor(edge), math.ceil(edge)):
                    assert run.steps_by(instant) == same.steps_by(instant), instant
    assert run.steps_by(t0 - 5) == same.steps_by(t0 - 5) == 0
    assert same.end_ns == run.end_ns and same.rest_at == run.rest_at


def test_a_run_pickles_for_the_step_process_with_its_plan() -> None:
    """realtime/wire.py pickles a Run (and its motion) to the step process."""
    a = accel_per_ns2(2000)
    fresh = move(at_rest(7), 1, 2000, 1 * MS, a)[0]  # its phases not made yet
    used = move(at_rest(7), -1, 3, 1 * MS, a)[0]
    _ = used.phases  # made
    _, state = fresh.cut(1 * S)
    moving = slow_to_rest(state, a)  # planned with Fractions
    endless = keep_rate(at_rest(0), 1, 2 * MS, a)[0]
    for run in (fresh, used, moving, endless):
        back = pickle.loads(pickle.dumps(run, protocol=pickle.HIGHEST_PROTOCOL))
        assert back == run and copy.deepcopy(run) == run
        count = run.count or 500
        for k in (1, 2, count // 2, count):
            assert back.time_of_step(k) == run.time_of_step(k)
        assert (back.end_ns, back.t0, back.steps_by(10**9)) == (
            run.end_ns,
            run.t0,
            run.steps_by(10**9),
        )


def test_runs_and_phases_stay_dataclasses_with_their_six_fields() -> None:
    """The integer plan is invisible: fields, replace, equality as before."""
    (run,) = move(at_rest(0), 1, 2000, 1 * MS, accel_per_ns2(2000))
    assert [f.name for f in dataclasses.fields(run) if f.compare] == [
        "direction",
        "t0",
        "u0",
        "v0",
        "phases",
        "count",
    ]
    fewer = dataclasses.replace(run, count=1000)
    assert (fewer.count, fewer.phases, fewer.t0) == (1000, run.phases, run.t0)
    assert fewer != run and dataclasses.replace(fewer, count=2000) == run
    first = run.phases[0]
    assert dataclasses.replace(first, acc=first.acc) == first
    assert dataclasses.astuple(first)[:4] == (0, 0, 0, accel_per_ns2(2000))
