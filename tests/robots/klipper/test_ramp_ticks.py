"""A ramped run's queue_step commands, as the driver fits them (fitting.RampTicks), pure.

The commands are replayed the MCU's way (stepper.c: the first step
``interval`` ticks after the one before, each next interval ``add`` longer)
and every step is checked against its exact tick: never late, at most
``max_error`` early, at most half its exact interval early; the segments the
driver records (``tick_of``, ``made_by``) are the replayed ticks, so a cut
stops at the right step even inside a segment with ``add``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.ramp_cases import MS, states
from halfstep.engine.plan import Run
from halfstep.engine.ramp import RampRun, State, accel_per_ns2, at_rest, keep_rate, move
from halfstep.engine.ramp_fit import TickClock
from halfstep.protocol.model import Motor
from halfstep.robots.klipper.fitting import (
    MAX_COUNT,
    QueueStep,
    RampTicks,
    ResetStepClock,
    SetNextStepDir,
    StepCommand,
    StepperQueue,
    run_clock,
)

CAP = 3000


def ramped(motion: RampRun, run_id: int = 1, interval_ns: int = MS) -> Run:
    return Run(
        run_id,
        Motor(0),
        motion.direction,
        motion.time_of_step(1),
        interval_ns,
        motion.count,
        motion,
    )


def replay(commands: list[StepCommand], tail: int | None = None) -> list[int]:
    """The ticks an MCU steps at for these commands (stepper.c's arithmetic)."""
    ticks: list[int] = []
    clock = tail
    for command in commands:
        if isinstance(command, ResetStepClock):
            clock = command.clock
        elif isinstance(command, QueueStep):
            assert clock is not None, "queue_step before any reset_step_clock"
            assert 1 <= command.count <= MAX_COUNT
            assert -(1 << 15) <= command.add < 1 << 15
            interval = command.interval
            for _ in range(command.count):
                assert 1 <= interval < 1 << 32
                clock += interval
                ticks.append(clock)
                interval += command.add
        else:
            assert isinstance(command, SetNextStepDir)
    return ticks


def check(run: Run, clock: TickClock, ticks: list[int], max_error_ns: int) -> None:
    """Every tick against its step's exact one (section 8's rule for drivers)."""
    error = Fraction(clock.scaled_ns(max_error_ns), clock.scale)
    previous_tick = None
    motion = run.motion
    assert motion is not None
    # The step before the run: the motion's start, or when it passed u = 0.
    before_ns = (
        math.ceil(motion.t0) if motion.v0 == 0 else math.floor(motion.t0 - motion.u0 / motion.v0)
    )
    before = Fraction(clock.scaled(before_ns), clock.scale)
    for k, tick in enumerate(ticks, 1):
        exact = Fraction(clock.scaled(run.step_ns(k)), clock.scale)
        assert tick <= exact, f"step {k} late"
        if previous_tick is not None:
            assert tick > previous_tick, f"step {k} not after the one before"
        if exact - before >= 2:  # under two ticks apart, on time is the only choice
            assert exact - tick <= error, f"step {k} more than max_error early"
            assert 2 * (exact - tick) <= exact - before, f"step {k} over half its interval"
        previous_tick, before = tick, exact


def fit_in_chunks(
    ticks: RampTicks, stepper: StepperQueue, limit: int | None, chunk: float, start: float
) -> list[StepCommand]:
    """Queue as the driver does: a horizon that moves on by ``chunk`` ticks."""
    commands: list[StepCommand] = []
    horizon = start
    limit = CAP if limit is None else min(limit, CAP)
    while ticks.queued < limit:
        more = ticks.fit_next(stepper, dir_value=1, limit=limit, horizon=horizon)
        if not more:
            horizon += chunk
            continue
        commands += more
    return commands


@settings(max_examples=30, deadline=None)
@given(
    start=states(),
    count=st.integers(1, 1500),
    direction=st.sampled_from([1, -1]),
    freq=st.sampled_from([16_000_000, 50_000_000, 180_000_000]),
    rate_error=st.sampled_from([Fraction(0), Fraction(3, 10**5), Fraction(-7, 10**5)]),
    max_error_us=st.sampled_from([5, 25, 100]),
    chunk_ms=st.sampled_from([1, 50, 250]),
    origin=st.integers(0, 2**33),
)
def test_random_ramps_are_never_late_and_never_too_early(
    *,
    start: tuple[State, Fraction, int],
    count: int,
    direction: int,
    freq: int,
    rate_error: Fraction,
    max_error_us: int,
    chunk_ms: int,
    origin: int,
) -> None:
    state, accel, interval = start
    clock = TickClock(0, origin, freq * (1 + rate_error))
    stepper = StepperQueue()
    for run_id, motion in enumerate(move(state, direction, count, interval, accel), 1):
        if motion.count == 0:
            continue  # a slow-down that rests on the step it is on: no step to queue
        run = ramped(motion, run_id, interval)
        ticks = RampTicks(run, clock, max_error_us * 1000)
        tail = stepper.tail
        first = ticks.ideal(1)
        try:
            commands = fit_in_chunks(
                ticks, stepper, run.count, chunk_ms * MS * freq / 1e9, first + 1
            )
        except ValueError as error:  # steps no MCU command can make (ramp_fit's own test)
            assert "cannot be queued" in str(error)
            return
        made = replay(commands, tail)
        assert len(made) == min(run.count or 0, CAP) == ticks.queued
        check(run, clock, made, max_error_us * 1000)
        # What the driver recorded is what the MCU makes: the cut's arithmetic.
        assert [ticks.tick_of(k) for k in range(1, len(made) + 1)] == made
        if made:
            middle = len(made) // 2 + 1
            assert ticks.made_by(made[middle - 1]) == middle
            assert ticks.made_by(made[middle - 1] - 1) == middle - 1


def test_a_ramp_is_few_commands_with_add_and_its_cruise_has_none() -> None:
    (motion,) = move(at_rest(0), 1, 10_000, 250_000, accel_per_ns2(20_000))
    run = ramped(motion, interval_ns=250_000)
    clock = TickClock(0, 0, 16_000_000)
    ticks = RampTicks(run, clock, 25_000)
    stepper = StepperQueue()
    commands: list[StepCommand] = []
    while ticks.queued < 10_000:
        commands += ticks.fit_next(stepper, dir_value=1, limit=10_000, horizon=math.inf)
    steps = [c for c in commands if isinstance(c, QueueStep)]
    check(run, clock, replay(commands), 25_000)
    assert len(steps) < 10_000 // 20
    assert any(c.add > 0 for c in steps) and any(c.add < 0 for c in steps)
    cruise = [c for c in steps if c.interval == 4000]  # 250 us at 16 MHz
    assert cruise and all(c.add == 0 for c in cruise)
    assert sum(c.count for c in cruise) > 8000


def test_a_cut_inside_a_segment_with_add_names_the_tick_between_two_steps() -> None:
    (motion,) = keep_rate(at_rest(0), 1, 500_000, accel_per_ns2(5000))
    run = ramped(motion, interval_ns=500_000)
    clock = TickClock(0, 0, 16_000_000)
    ticks = RampTicks(run, clock, 25_000)
    stepper = StepperQueue()
    commands: list[StepCommand] = []
    while more := ticks.fit_next(stepper, dir_value=1, limit=None, horizon=6_400_000):
        commands += more  # 400 ms of steps
    made = replay(commands)
    segment = next(s for s in ticks.segments if s.add != 0 and s.count > 4)
    keep = segment.k0 + segment.count // 2
    assert ticks.made_by(made[keep - 1]) == keep
    ticks.truncate(keep)
    assert ticks.queued == keep
    assert [ticks.tick_of(k) for k in range(1, keep + 1)] == made[:keep]


def test_a_late_start_moves_every_step_later_and_keeps_the_bound() -> None:
    (motion,) = move(at_rest(10 * MS), 1, 300, MS, accel_per_ns2(4000))
    run = ramped(motion)
    clock = TickClock(0, 0, 16_000_000)
    ticks = RampTicks(run, clock, 25_000)
    ticks.shift(1234.5)
    stepper = StepperQueue()
    commands: list[StepCommand] = []
    while ticks.queued < 300:
        commands += ticks.fit_next(stepper, dir_value=1, limit=300, horizon=math.inf)
    shifted = TickClock(0, 1235, 16_000_000)
    check(run, shifted, replay(commands), 25_000)


def test_the_run_clock_is_never_later_than_the_estimate() -> None:
    clock = run_clock(5 * MS, 80_000.0, 0.016)
    assert clock.scaled(5 * MS) <= 80_000 * clock.scale
    assert clock.scaled(5 * MS) > 79_998 * clock.scale
    assert Fraction(clock.freq) == 16_000_000


def test_a_constant_run_is_refused() -> None:
    with pytest.raises(ValueError, match="ramped run"):
        RampTicks(Run(1, Motor(0), 1, MS, MS, 10), TickClock(0, 0, 16_000_000), 25_000)


def test_a_limit_lowered_before_the_steps_are_sent_is_kept_exactly() -> None:
    (motion,) = keep_rate(at_rest(0), 1, 300_000, accel_per_ns2(8000))
    run = ramped(motion, interval_ns=300_000)
    clock = TickClock(0, 0, 16_000_000)
    ticks = RampTicks(run, clock, 25_000)
    stepper = StepperQueue()
    commands: list[StepCommand] = []
    while more := ticks.fit_next(stepper, dir_value=1, limit=None, horizon=1_600_000):
        commands += more  # 100 ms of steps: into the speed-up
    queued = ticks.queued
    while more := ticks.fit_next(stepper, dir_value=1, limit=queued + 7, horizon=math.inf):
        commands += more
    assert ticks.queued == queued + 7
    made = replay(commands)
    check(run, clock, made, 25_000)
    assert len(made) == queued + 7
