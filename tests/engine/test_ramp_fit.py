"""Klipper's queue_step fitting of a ramped run (halfstep.engine.ramp_fit).

Every fitted step is replayed tick by tick, the MCU's way (each step
``interval`` ticks after the one before, the interval growing by ``add``),
and checked against its exact tick: never late, at most ``max_error`` early,
never more than half its exact interval early, strictly after the step
before; every field inside its wire type (count a uint16, add an int16,
interval a uint32).
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine.ramp import (
    RampRun,
    State,
    accel_per_ns2,
    at_rest,
    keep_rate,
    move,
    slow_to_rest,
)
from halfstep.engine.ramp_fit import (
    DEFAULT_MAX_ERROR_NS,
    MAX_INTERVAL,
    MAX_SEGMENT_COUNT,
    Segment,
    TickClock,
    queue_steps,
)

from .ramp_cases import MS, S, states

CAP = 20_000


def replay(
    run: RampRun,
    clock: TickClock,
    segments: list[Segment],
    previous: int,
    max_error_ns: int,
    *,
    before_ns: int = 0,
) -> int:
    """Check every queued step against its exact tick; returns the steps made.

    ``previous`` is the tick of the step before (``before_ns``, exact).
    """
    k = 0
    exact_before = clock.scaled(before_ns)
    error = clock.scaled_ns(max_error_ns)
    tick_before = previous
    for segment in segments:
        assert 1 <= segment.count <= MAX_SEGMENT_COUNT == 65_535
        assert -32_768 <= segment.add <= 32_767
        assert 1 <= segment.interval < 2**32
        for i in range(segment.count):
            k += 1
            tick = segment.tick(previous, i)
            assert tick > tick_before, f"step {k} not after the one before"
            tick_before = tick
            scaled = tick * clock.scale
            exact = clock.scaled(run.time_of_step(k))
            assert scaled <= exact, f"step {k} late"
            early = exact - scaled
            gap = exact - exact_before
            if gap >= 2 * clock.scale:  # under two ticks apart, on time is the only choice
                assert early <= error, f"step {k} more than max_error early"
                assert 2 * early <= gap, f"step {k} more than half its interval early"
            exact_before = exact
        previous = segment.last_tick(previous)
    return k


def step_before(run: RampRun) -> int:
    """When the step before the run was due: the motion passed ``u = 0`` then (or it starts)."""
    if run.v0 == 0:
        return math.ceil(run.t0)
    return math.floor(run.t0 - run.u0 / run.v0)


def fit(run: RampRun, clock: TickClock, max_error_ns: int = DEFAULT_MAX_ERROR_NS) -> int:
    """Fit ``run`` after the tick of the step before it; replay it; the steps made.

    At most its first 20,000 steps (a slow-down from 3x the rate at A = 7
    has millions: the fit is lazy, and its cost per step is what matters).
    """
    before = step_before(run)
    previous = math.floor(Fraction(clock.scaled(before), clock.scale))
    last = min(run.count if run.count is not None else CAP, CAP)
    segments = list(
        queue_steps(
            run,
            clock,
            previous_tick=previous,
            previous_ns=before,
            last=last,
            max_error_ns=max_error_ns,
        )
    )
    return replay(run, clock, segments, previous, max_error_ns, before_ns=before)


@settings(max_examples=40, deadline=None)
@given(
    start=states(),
    count=st.integers(1, 1500),
    direction=st.sampled_from([1, -1]),
    freq=st.sampled_from([16_000_000, 72_000_000, 180_000_000, Fraction(15_999_997, 1)]),
    max_error_us=st.sampled_from([1, 5, 25, 50]),
    origin=st.integers(0, 10**9),
)
def test_queue_steps_are_never_late_and_never_too_early(
    *,
    start: tuple[State, Fraction, int],
    count: int,
    direction: int,
    freq: int | Fraction,
    max_error_us: int,
    origin: int,
) -> None:
    state, accel, interval = start
    clock = TickClock(0, origin, freq)
    for run in move(state, direction, count, interval, accel):  # a reversal: one run each way
        try:
            assert fit(run, clock, max_error_us * 1000) == min(run.count or 0, CAP)
        except ValueError as error:
            # Refused only where no MCU command can say it: a creep to rest
            # (decisions.md 8, literally) leaves a gap wider than an interval
            # field holds; a start far faster than the rate puts two steps
            # within one tick.
            assert "cannot be queued" in str(error)
            assert run.count is not None
            ks = range(1, min(run.count, CAP) + 1)
            times = [step_before(run)] + [run.time_of_step(k) for k in ks]
            gaps = [b - a for a, b in itertools.pairwise(times)]
            if "closer together than one MCU tick" in str(error):
                assert min(gaps) * Fraction(freq) / S < 1
            else:
                assert max(gaps) * Fraction(freq) / S > MAX_INTERVAL


@settings(max_examples=25, deadline=None)
@given(
    accel=st.integers(50, 200_000),
    interval=st.integers(20_000, 5 * MS),
    count=st.integers(1, 3000),
)
def test_random_trapezoids_and_triangles_fit_at_the_default_bound(
    accel: int, interval: int, count: int
) -> None:
    (run,) = move(at_rest(0), 1, count, interval, accel_per_ns2(accel))
    assert fit(run, TickClock(0, 0, 72_000_000)) == count


def test_a_cruise_is_full_segments_whatever_its_length() -> None:
    (run,) = move(at_rest(0), 1, 10**9, 1 * MS, accel_per_ns2(2500))
    clock = TickClock(0, 0, 16_000_000)
    segments = queue_steps(run, clock, previous_tick=0, previous_ns=0)
    ramp_up = []
    for segment in segments:
        ramp_up.append(segment)
        if segment.add == 0 and segment.count == 65_535:
            break
    cruise = [next(segments) for _ in range(1000)]  # 65 million steps: no per-step work
    assert all(s == Segment(16_000, 65_535, 0) for s in cruise)  # 1 ms = 16000 ticks
    assert sum(s.count for s in ramp_up[:-1]) < 300  # the 200 steps up, then the cruise


def test_a_long_run_splits_its_counts_at_65535_and_ends_on_its_last_step() -> None:
    count = 3 * 65_535 + 1234
    (run,) = move(at_rest(0), 1, count, 1 * MS, accel_per_ns2(100_000))
    clock = TickClock(0, 0, 16_000_000)
    segments = list(queue_steps(run, clock, previous_tick=0, previous_ns=0))
    assert sum(s.count for s in segments) == count
    assert max(s.count for s in segments) == 65_535
    assert replay(run, clock, segments, 0, DEFAULT_MAX_ERROR_NS) == count


def test_a_ramp_uses_add_and_far_fewer_segments_than_steps() -> None:
    (run,) = move(at_rest(0), 1, 4000, 100_000, accel_per_ns2(20_000))
    clock = TickClock(0, 0, 72_000_000)
    segments = list(queue_steps(run, clock, previous_tick=0, previous_ns=0))
    assert replay(run, clock, segments, 0, DEFAULT_MAX_ERROR_NS) == 4000
    assert any(s.add != 0 for s in segments)
    assert len(segments) < 4000 // 10


@pytest.mark.parametrize(
    ("accel", "interval_ns", "freq"),
    [(500, 2 * MS, 16_000_000), (2000, MS, 16_000_000), (20_000, 250_000, 72_000_000)],
)
def test_a_ramp_from_rest_starts_with_two_steps_a_segment(
    accel: int, interval_ns: int, freq: int
) -> None:
    # Near rest the intervals shrink too fast for three steps to share one
    # add within 25 us, but two always can: the speed-up is not a segment a
    # step (as it was while an add was tried only once add = 0 fitted three).
    (run,) = move(at_rest(0), 1, 400, interval_ns, accel_per_ns2(accel))
    clock = TickClock(0, 0, freq)
    segments = list(queue_steps(run, clock, previous_tick=0, previous_ns=0))
    assert replay(run, clock, segments, 0, DEFAULT_MAX_ERROR_NS) == 400
    singles = sum(s.count == 1 for s in segments)
    assert singles <= 8, [s.count for s in segments]
    assert all(s.count >= 2 for s in segments[3:-4])


def test_a_run_without_end_is_fitted_lazily() -> None:
    (run,) = keep_rate(at_rest(0), -1, 500_000, accel_per_ns2(4000))
    clock = TickClock(0, 0, 16_000_000)
    segments = queue_steps(run, clock, previous_tick=0, previous_ns=0, last=50_000)
    fitted = list(segments)
    assert sum(s.count for s in fitted) == 50_000
    assert fitted[-1].add == 0 and fitted[-1].interval == 8_000  # 0.5 ms at 16 MHz


def test_a_tighter_bound_costs_more_segments_never_an_error() -> None:
    (run,) = move(at_rest(0), 1, 2000, 200_000, accel_per_ns2(10_000))
    clock = TickClock(0, 0, 72_000_000)
    counts = {}
    for error_us in (1, 25, 100):
        segments = list(
            queue_steps(run, clock, previous_tick=0, previous_ns=0, max_error_ns=error_us * 1000)
        )
        assert replay(run, clock, segments, 0, error_us * 1000) == 2000
        counts[error_us] = len(segments)
    assert counts[1] > counts[25] >= counts[100]


def test_the_fit_follows_a_stop_of_a_motor_at_speed() -> None:
    (cruise,) = keep_rate(at_rest(0), 1, 1 * MS, accel_per_ns2(2000))
    _, state = cruise.cut(1 * S)
    stop = slow_to_rest(state, accel_per_ns2(2000))
    assert stop.count == 250
    assert fit(stop, TickClock(0, 0, 16_000_000)) == 250
