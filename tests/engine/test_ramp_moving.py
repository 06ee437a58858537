"""Ramped re-plans from a moving motor, against an independent Fraction reference.

A move, a ``U`` and a slow-down to rest planned while the motor moves (a cut
during a cruise, a change of speed) are planned in integers (docs/ramps.md,
section 6). The reference here knows only section 8 and the documented
shapes: change to the rate at A, cruise, and the uniform slow-down that
rests on the last half-step at the first whole ns at or after the fastest
end; the uniform slow-down to the first whole half-step at or beyond the
stopping point. It solves each step's instant from the equations of motion
in ``Fraction`` (square roots floored exactly, checked by squaring) and every
sampled step must be on the same nanosecond (the issue allows 1 ns).
"""

from __future__ import annotations

import copy
import math
import pickle
from fractions import Fraction

from hypothesis import assume, given, settings
from hypothesis import strategies as st

from halfstep.engine.ramp import (
    CREEP_GRID,
    RampRun,
    State,
    accel_per_ns2,
    at_rest,
    keep_rate,
    move,
    slow_to_rest,
)

from .ramp_cases import MS, S, accels, check_physics, intervals, states
from .test_ramp_reference import floor_root

# Speeds from a crawl to three times the rate, positions anywhere in (-1, 1).
moving = st.tuples(
    st.integers(0, 10**12),
    st.integers(0, 10**9),
    st.sampled_from([1, 2, 3, 7, 1000, 12345, 2**61 - 1]),
    st.sampled_from([1, -1]),
    st.integers(1, 3000),
    st.sampled_from([1, -1]),
)
counts = st.one_of(st.integers(1, 50), st.integers(1, 5000), st.integers(10**6, 10**15))


def a_state(draw: st.DrawFn) -> tuple[State, Fraction, int]:
    """A moving state: a random exact one, or a ramped run cut at a random instant."""
    if draw(st.booleans()):
        state, accel, interval = draw(states())
        assume(not state.at_rest)
        return state, accel, interval
    t0, u_num, u_den, u_sign, v_milli, direction = draw(moving)
    u = u_sign * Fraction(u_num % u_den, u_den)
    interval = draw(intervals)
    accel = accel_per_ns2(draw(accels))
    return State(Fraction(t0), direction, u, Fraction(v_milli, 1000 * interval)), accel, interval


def step_times(
    t0: Fraction,
    pieces: list[tuple[Fraction, Fraction | None]],
    u0: Fraction,
    v0: Fraction,
    ks: list[int],
) -> dict[int, int]:
    """Step k's instant (floored) of a motion of ``(acc, duration)`` pieces, for each k."""
    found: dict[int, int] = {}
    t, u, v = t0, u0, v0
    for acc, duration in pieces:
        u_end = None if duration is None else u + v * duration + acc * duration * duration / 2
        for k in ks:
            if k in found or (u_end is not None and k > u_end) or k <= u:
                continue
            if acc == 0:  # u + v tau = k
                found[k] = math.floor(t + (k - u) / v)
            elif acc > 0:  # tau = (-v + sqrt(v**2 + 2 acc (k - u))) / acc
                found[k] = floor_root(t - v / acc, 1, (v * v + 2 * acc * (k - u)) / (acc * acc))
            else:  # the earlier root: tau = (v - sqrt(v**2 + 2 acc (k - u))) / -acc
                found[k] = floor_root(t - v / acc, -1, (v * v + 2 * acc * (k - u)) / (acc * acc))
        if duration is None:
            break
        t, u, v = t + duration, u_end, v + acc * duration
    return found


def sample(count: int) -> list[int]:
    return sorted(k for k in {1, 2, 3, count // 3, count // 2, count - 1, count} if 1 <= k <= count)


def check_plan(run: RampRun, reference: dict[int, int]) -> None:
    """Every sampled step on the reference's nanosecond, and the steps due around it."""
    assert reference
    for k, t in reference.items():
        assert run.time_of_step(k) == t, k
        due_before = run.steps_by(t - 1)
        assert run.steps_by(t) >= k and (due_before < k or run.time_of_step(k - 1) == t)


def check_rebuilt(run: RampRun) -> None:
    """The run is exactly its Fraction phases: rebuilt from them, it answers the same."""
    same = RampRun(run.direction, run.t0, run.u0, run.v0, run.phases, run.count)
    assert same == run and hash(same) == hash(run) and repr(same) == repr(run)
    back = pickle.loads(pickle.dumps(run, protocol=pickle.HIGHEST_PROTOCOL))
    assert back == run and copy.deepcopy(run) == run
    count = run.count if run.count is not None else 10**6
    for k in sample(count):
        t = run.time_of_step(k)
        assert same.time_of_step(k) == t == back.time_of_step(k), k
        for instant in (t - 1, t, t + 1):
            assert run.steps_by(instant) == same.steps_by(instant), instant
    for phase in run.phases:
        for edge in (phase.t_start, phase.t_end):
            if edge is not None:
                for instant in (math.floor(edge) - 1, math.floor(edge), math.ceil(edge)):
                    assert run.steps_by(instant) == same.steps_by(instant), instant
    assert (same.end_ns, same.rest_at) == (run.end_ns, run.rest_at)


@settings(max_examples=300, deadline=None)
@given(start=st.composite(a_state)(), count=counts)
def test_a_move_from_a_moving_motor_is_the_reference(
    start: tuple[State, Fraction, int], count: int
) -> None:
    """Same direction, room to stop: the fastest motion to rest on n, ended on a whole ns.

    Change to the rate at A, cruise, and the slow-down that fits; when that
    leaves no cruise (a triangle, or a stretch longer than the cruise), up at
    A to the peak that fits, then uniformly down. (A motion that must first
    slow down at A, then more gently, is the ``Fraction`` planner's.)
    """
    state, a, interval = start
    vc = Fraction(1, interval)
    t0, u0, v0 = state.t, state.u, state.v
    distance = count - u0
    assume(distance >= v0 * v0 / (2 * a))  # it can stop within the move
    change = abs(vc - v0) / a
    d_change = abs(vc * vc - v0 * v0) / (2 * a)
    cruise_exact = (distance - d_change - vc * vc / (2 * a)) / vc
    if cruise_exact >= 0:
        rest = math.ceil(t0 + change + cruise_exact + vc / a)
    else:  # a triangle: peak w, w**2 = a D + v0**2 / 2, at rest (2 w - v0) / a later
        rest = -floor_root(v0 / a - t0, -1, (4 * a * distance + 2 * v0 * v0) / (a * a))
    span = rest - t0
    left_t, left_d = span - change, distance - d_change
    down = 2 * (vc * left_t - left_d) / vc
    cruise = left_t - down
    pieces: list[tuple[Fraction, Fraction | None]]
    if left_t >= 0 and left_d >= 0 and cruise >= 0 and down > 0:
        pieces = [(a if vc > v0 else -a, change), (Fraction(0), cruise), (-vc / down, down)]
    else:
        assume(2 * distance >= v0 * span)
        up = (2 * distance - v0 * span) / (v0 + a * span)
        peak = v0 + a * up
        assert peak <= max(v0, vc)
        pieces = [(a, up), (-peak / (span - up), span - up)]
    (run,) = move(state, state.direction, count, interval, a)
    assert (run.count, run.end_ns, run.rest_at, run.direction) == (
        count,
        rest,
        rest,
        state.direction,
    )
    assert (run.t0, run.u0, run.v0) == (t0, u0, v0)
    check_plan(run, step_times(t0, pieces, u0, v0, sample(count)))
    check_physics(run, a, vc)
    check_rebuilt(run)


def creep_cap(a: Fraction, interval: int | None) -> Fraction:
    """docs/ramps.md, section 5: sqrt(2A) floored onto a 1e-18 grid, never above the rate."""
    grid = CREEP_GRID
    cap = Fraction(math.isqrt(math.floor(2 * a * grid * grid)), grid)
    return cap if interval is None else min(cap, Fraction(1, interval))


@settings(max_examples=300, deadline=None)
@given(start=st.composite(a_state)(), rate_known=st.booleans())
def test_a_slow_down_to_rest_is_the_reference(
    start: tuple[State, Fraction, int], rate_known: bool
) -> None:
    """Uniform, to the first whole half-step at or beyond the stopping point (section 8)."""
    state, a, interval = start
    cap_interval = interval if rate_known else None
    t0, u0, v0 = state.t, state.u, state.v
    assume(v0 >= creep_cap(a, cap_interval))  # the creep is the Fraction planner's
    target = math.ceil(u0 + v0 * v0 / (2 * a))
    distance = target - u0
    deceleration = v0 * v0 / (2 * distance)
    assert deceleration <= a
    rest = t0 + 2 * distance / v0
    run = slow_to_rest(state, a, cap_interval)
    assert (run.count, run.rest_at, run.end_ns) == (target, rest, math.ceil(rest))
    check_plan(run, step_times(t0, [(-deceleration, rest - t0)], u0, v0, sample(target)))
    check_physics(run, a, v0)
    check_rebuilt(run)


@settings(max_examples=200, deadline=None)
@given(start=st.composite(a_state)(), new_interval=intervals)
def test_a_change_of_speed_for_ever_is_the_reference(
    start: tuple[State, Fraction, int], new_interval: int
) -> None:
    """``U`` from a motion the same way: change to the new rate at A, keep it."""
    state, a, _ = start
    vc = Fraction(1, new_interval)
    t0, u0, v0 = state.t, state.u, state.v
    (run,) = keep_rate(state, state.direction, new_interval, a)
    assert (run.count, run.end_ns, run.rest_at) == (None, None, None)
    pieces: list[tuple[Fraction, Fraction | None]] = [
        (a if vc > v0 else -a, abs(vc - v0) / a),
        (Fraction(0), None),
    ]
    ks = [*sample(10**6), 10**12]
    check_plan(run, step_times(t0, pieces, u0, v0, ks))
    check_physics(run, a, vc)
    check_rebuilt(run)


def test_a_cut_during_a_cruise_then_a_faster_move() -> None:
    """Cruising at 500 half-steps/s, cut at 1.000039595 s, then ``H 10**9`` at 1 ms a step."""
    a = accel_per_ns2(2000)
    (cruise,) = keep_rate(at_rest(0), 1, 2 * MS, a)
    t0 = S + 39_595
    _, state = cruise.cut(t0)
    assert (state.u, state.v) == (Fraction(207_919, 400_000), Fraction(1, 2 * MS))
    (run,) = move(state, 1, 10**9, MS, a)
    # Up at A from 500 to 1,000 half-steps/s in 0.25 s (187.5 half-steps), a
    # cruise, down at A in 0.5 s (250): the whole takes 10**6 s + 0.3119802025 s
    # (the cruise is 10**9 - 0.5197975 - 437.5 half-steps at 1 ms), to the next ns.
    first = run.phases[0]
    assert (first.acc, first.t_end, first.u_end) == (a, t0 + S // 4, state.u + Fraction(375, 2))
    assert run.end_ns == t0 + 10**15 + 311_980_203
    # The end moved 0.5 ns later: the slow-down is 1 ns longer, a hair under A.
    last = run.phases[-1]
    assert (last.t_start, last.acc) == (run.end_ns - 500_000_001, -Fraction(1, MS) / 500_000_001)
    reference = step_times(state.t, [(a, Fraction(S, 4))], state.u, state.v, [1, 2, 187])
    assert [run.time_of_step(k) for k in (1, 2, 187)] == [reference[k] for k in (1, 2, 187)]
    assert run.steps_by(run.end_ns - 1) == 10**9 - 1 and run.steps_by(run.end_ns) == 10**9
    check_rebuilt(run)
