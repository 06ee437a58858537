"""Ramps, the pure core (halfstep.engine.ramp, ramp_moving, ramp_fit), as the engine plans them.

- Planning: one ramped ``H`` move from rest (``ramp.move``, the description:
  its phases and their integer coefficients, then what the engine asks of
  it at once: its first step for the ``Run`` and its end) against the
  constant-rate plan of the same instruction (``motion.plan_instruction``,
  its ``Run`` and its last step), for 10 and 10**9 half-steps; and a ramped
  re-plan from a motor at speed (a cut state, the same direction): ``H``
  (one with no cruise, a triangle, too), the slow-down to rest after a stop,
  and a ``U`` at a new rate. To
  compare with an older ``ramp.py``, run this module with that version's
  ``src`` first on ``PYTHONPATH``. Then the k-th step time for k = 5 and
  k = 5 * 10**8: O(1), an ``isqrt`` or a division; and the steps due by an
  instant (``steps_by``, what ``Run.steps_until`` asks) in the speed-up and
  in the cruise.
- Klipper: the ``queue_step`` segments a ramp of 1,000 and 10,000 steps
  fits into at ``max_error_us = 25`` (a triangle at A = 2,000 and 20,000
  half-steps/s^2 toward 20,000 half-steps/s, 16 and 72 MHz MCU clocks), and
  the host CPU (``time.process_time_ns``) to fit them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from decimal import Decimal
from fractions import Fraction

from bench import Timing, heading, human_ns, ratio_row, row
from halfstep.engine import ramp
from halfstep.engine.motion import plan_instruction
from halfstep.engine.plan import Run
from halfstep.engine.ramp_fit import Segment, TickClock, queue_steps
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import Motor
from halfstep.protocol.parser import parse

PLANS = 2_000
REPEAT = 7
INTERVAL_NS = 1_000_000
ACCEL = ramp.accel_per_ns2(2000)


def _cpu(batch: Callable[[], object], ops: int, repeat: int = REPEAT) -> Timing:
    """Like ``bench.measure``, in CPU time (``process_time_ns``): steadier on a shared machine."""
    samples = []
    for _ in range(repeat):
        start = time.process_time_ns()
        batch()
        samples.append((time.process_time_ns() - start) / ops)
    return Timing(tuple(samples))


def _constant(steps: int) -> Timing:
    (instruction,) = parse(f"C!W!0,R,H,{steps},1").instruction_set.instructions  # type: ignore[union-attr]
    spec = DEFAULT_ARM.motors[Motor(0)]

    def batch() -> None:
        for i in range(PLANS):
            planned = plan_instruction(
                instruction, spec, t0_ns=i, interval_ns=INTERVAL_NS, counter=0, carry=Fraction(0)
            )
            run = Run(i, Motor(0), planned.direction, i + INTERVAL_NS, INTERVAL_NS, planned.count)
            assert run.last_ns is not None  # the instruction's end

    return _cpu(batch, PLANS)


def _ramped(steps: int) -> Timing:
    (instruction,) = parse(f"C!W!0,R,H,{steps},1").instruction_set.instructions  # type: ignore[union-attr]
    spec = DEFAULT_ARM.motors[Motor(0)]

    def batch() -> None:
        for i in range(PLANS):
            planned = plan_instruction(
                instruction, spec, t0_ns=i, interval_ns=INTERVAL_NS, counter=0, carry=Fraction(0)
            )
            assert planned.count is not None
            (motion,) = ramp.move(
                ramp.at_rest(i), planned.direction, planned.count, INTERVAL_NS, ACCEL
            )
            first = motion.time_of_step(1)
            Run(i, Motor(0), planned.direction, first, INTERVAL_NS, planned.count, motion)
            assert motion.end_ns is not None  # the instruction's end

    return _cpu(batch, PLANS)


def _replanned(steps: int | str) -> Timing:
    """From a cut during a cruise at half the rate: ``H steps``, a stop, or ``U`` at the rate.

    ``"triangle"``: ``H 10`` from a cut 50 ms into a move from rest (at some
    50 half-steps/s: no cruise).
    """
    if steps == "triangle":
        (start,) = ramp.move(ramp.at_rest(0), 1, 2_000, INTERVAL_NS, ACCEL)
        states = [start.cut(50_000_000 + 7_919 * i)[1] for i in range(PLANS)]
        steps = 10
    else:
        (cruise,) = ramp.keep_rate(ramp.at_rest(0), 1, 2 * INTERVAL_NS, ACCEL)
        states = [cruise.cut(10**9 + 7_919 * i)[1] for i in range(PLANS)]

    def plan(state: ramp.State) -> tuple[ramp.RampRun, ...]:
        if steps == "stop":
            return (ramp.slow_to_rest(state, ACCEL, 2 * INTERVAL_NS),)
        if steps == "U":
            return ramp.keep_rate(state, 1, INTERVAL_NS, ACCEL)
        assert isinstance(steps, int)
        return ramp.move(state, 1, steps, INTERVAL_NS, ACCEL)  # more if it overshoots

    def batch() -> None:
        for i, state in enumerate(states):
            runs = plan(state)
            first = runs[0].time_of_step(1)
            Run(i, Motor(0), 1, first, INTERVAL_NS, runs[0].count, runs[0])
            assert runs[-1].end_ns is not None or runs[-1].count is None

    return _cpu(batch, PLANS)


def _interleaved(
    first: Callable[[], Timing], second: Callable[[], Timing]
) -> tuple[Timing, Timing]:
    """Both measured in turns, ``REPEAT`` times each: a load that comes and goes hits both."""
    a: list[float] = []
    b: list[float] = []
    for _ in range(REPEAT):
        a.extend(first().samples)
        b.extend(second().samples)
    return Timing(tuple(a)), Timing(tuple(b))


def bench_planning() -> None:
    print(f"  {PLANS:,} plans of one instruction each; A = 2000 half-steps/s^2, 1 ms a step")
    print(f"  (CPU time; constant and ramped measured in turns, {REPEAT} x {REPEAT} batches each)")
    figures = {}
    for steps in (10, 10**9):
        constant, ramped = _interleaved(lambda s=steps: _constant(s), lambda s=steps: _ramped(s))
        figures[steps] = ramped
        print(row(f"constant rate, H {steps:,}", constant, "plan"))
        print(row(f"ramped from rest, H {steps:,}", ramped, "plan"))
        print(ratio_row("  ramped / constant (best)", ramped.best / constant.best, "target <= 2x"))
        print(ratio_row("  ramped / constant (medians)", ramped.median / constant.median))
    long, short = figures[10**9], figures[10]
    print(ratio_row("ramped: 10**9 / 10 steps (best)", long.best / short.best, "target ~1x"))
    print(ratio_row("ramped: 10**9 / 10 steps (medians)", long.median / short.median))
    for steps in (10, 10**9):
        print(row(f"ramped re-plan at speed, H {steps:,}", _replanned(steps), "plan"))
    print(row("ramped re-plan at speed, H 10, a triangle", _replanned("triangle"), "plan"))
    print(row("ramped re-plan at speed, a stop", _replanned("stop"), "plan"))
    print(row("ramped re-plan at speed, U at the rate", _replanned("U"), "plan"))
    (run,) = ramp.move(ramp.at_rest(0), 1, 10**9, INTERVAL_NS, ACCEL)
    for k in (5, 5 * 10**8):
        timing = _cpu(lambda k=k: [run.time_of_step(k) for _ in range(10_000)], 10_000)
        print(row(f"time_of_step({k:,}) of a 10**9 run", timing, "call"))
    for t_ns, where in ((100_000_000, "speed-up"), (10**12, "cruise")):
        timing = _cpu(lambda t=t_ns: [run.steps_by(t) for _ in range(10_000)], 10_000)
        print(row(f"steps_by(t) of a 10**9 run, in its {where}", timing, "call"))


def _fit(steps: int, accel: int, freq: int) -> tuple[list[Segment], float, float]:
    (run,) = ramp.move(ramp.at_rest(0), 1, steps, 50_000, ramp.accel_per_ns2(Decimal(accel)))
    assert run.phases[1].acc < 0, "a triangle: every step on a ramp"
    clock = TickClock(0, 0, freq)
    cpu = []
    segments: list[Segment] = []
    for _ in range(5):
        start = time.process_time_ns()
        segments = list(queue_steps(run, clock, previous_tick=0, previous_ns=0))
        cpu.append(time.process_time_ns() - start)
    return segments, min(cpu), sorted(cpu)[len(cpu) // 2]


def bench_klipper() -> None:
    print("  queue_step segments at max_error_us = 25; host CPU best / median of 5 fits")
    for accel in (2_000, 20_000):
        for freq in (16_000_000, 72_000_000):
            for steps in (1_000, 10_000):
                segments, best, median = _fit(steps, accel, freq)
                print(
                    f"  ramp of {steps:>6,} steps, A = {accel:>6,}, {freq // 10**6:>2} MHz:"
                    f" {len(segments):>5,} segments ({steps / len(segments):5.1f} steps each),"
                    f" CPU {human_ns(best):>9} best, {human_ns(median):>9} median"
                )


def main() -> None:
    heading("Ramps (core only): planning")
    bench_planning()
    heading("Ramps (core only): Klipper queue_step fitting")
    bench_klipper()


if __name__ == "__main__":
    main()
