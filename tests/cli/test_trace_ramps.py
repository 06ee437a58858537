"""``--trace`` of a ramped run: each phase named (cli/trace.py, docs/ramps.md).

The runs are built by hand (``ramp.move`` + ``plan.Run``), as the engine will
make them for a motor with ``accel``; the last test runs the engine itself to
check its ramp events are traced.
"""

from __future__ import annotations

from fractions import Fraction

from halfstep.cli.trace import describe, describe_motion, speed_text
from halfstep.engine import ramp
from halfstep.engine.events import InstructionStarted, RunShortened
from halfstep.engine.plan import Run
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import Motor
from halfstep.protocol.parser import parse

from .conftest import instruction

MS = 1_000_000
A2000 = ramp.accel_per_ns2(2000)


def started(line: str, run: Run | None, end_ns: int | None) -> str:
    event = InstructionStarted(
        0, 1, run.motor if run else Motor.BASE, instruction(line), run, end_ns
    )
    return describe(event, DEFAULT_ARM)


def test_issue_21_example_is_named_phase_by_phase() -> None:
    (motion,) = ramp.move(ramp.at_rest(0), 1, 2000, 1 * MS, A2000)
    run = Run(1, Motor.BASE, 1, motion.time_of_step(1), 1 * MS, 2000, motion)
    assert started("C!W!0,R,H,2000,1", run, motion.end_ns) == (
        "  motor 0 (base) started 0,R,H,2000,1: 2000 half-steps (counter +1 each), ramped:"
        " speeding up from 0 to 1000 half-steps/s over 250 half-steps,"
        " cruising at 1000 half-steps/s for 1500 half-steps,"
        " slowing down from 1000 half-steps/s to rest over 250 half-steps,"
        " resting on half-step 2000 of the run at 2.500000, until 2.500000"
    )


def test_a_triangle_an_endless_cruise_and_a_slow_down_to_rest() -> None:
    (triangle,) = ramp.move(ramp.at_rest(0), -1, 3, 1 * MS, A2000)
    # 2 sqrt(3 / 2000) s = 77_459_666.9 ns: rests at 77_459_667; peak 2 * 3 / T half-steps/ns
    assert triangle.end_ns == 77_459_667
    assert describe_motion(Motor.SHOULDER, triangle) == (
        "speeding up from 0 to 77.459 half-steps/s over 1 half-step,"
        " slowing down from 77.459 half-steps/s to rest over 2 half-steps,"
        " resting on half-step 3 of the run at 0.077459"
    )
    (endless,) = ramp.keep_rate(ramp.at_rest(0), 1, 2 * MS, A2000)
    run = Run(2, Motor.PLIER, 1, endless.time_of_step(1), 2 * MS, None, endless)
    assert started("C!W!5,R,U,0,2", run, None) == (
        "  motor 5 (plier) started 5,R,U,0,2: no end (counter +1 each), ramped:"
        " speeding up from 0 to 500 steps/s over 62 steps,"
        " cruising at 500 steps/s until stopped, until stopped"
    )
    _, state = endless.cut(1_000 * MS)  # 500/s since 0.25 s: STOP ALL slows it at A
    stop = ramp.slow_to_rest(state, A2000)
    assert describe_motion(Motor.PLIER, stop) == (
        "slowing down from 500 steps/s to rest over 63 steps,"
        " resting on step 63 of the run at 1.250000"
    )


def test_a_creep_speeds_up_then_slows_down_to_the_next_half_step() -> None:
    (motion,) = ramp.move(ramp.at_rest(0), 1, 100, 1 * MS, A2000)
    _, state = motion.cut(1_000)
    creep = ramp.slow_to_rest(state, A2000)
    assert describe_motion(Motor.BASE, creep) == (
        "speeding up from 0.002 to 44.721 half-steps/s before its next half-step,"
        " slowing down from 44.721 half-steps/s to rest over 1 half-step,"
        " resting on half-step 1 of the run at 0.044721"
    )


def test_speeds_are_truncated_to_three_decimals() -> None:
    assert speed_text(Fraction(1, MS)) == "1000"
    assert speed_text(Fraction(2, 3 * MS)) == "666.666"
    assert speed_text(Fraction(1, 2 * 10**12)) == "0"
    assert speed_text(Fraction(3, 2 * 10**9)) == "1.5"


def test_a_constant_rate_run_reads_as_before() -> None:
    run = Run(1, Motor.BASE, 1, 1 * MS, 1 * MS, 10, None)
    assert started("C!W!0,R,H,10,1", run, 10 * MS) == (
        "  motor 0 (base) started 0,R,H,10,1: 10 half-steps (counter +1 each),"
        " one every 0.001000 s, until 0.010000"
    )


def test_the_engines_slow_down_after_a_stop_all_is_traced_as_a_run_of_its_own() -> None:
    from dataclasses import replace

    from halfstep.cli.trace import tracer
    from halfstep.engine import Engine

    base = replace(DEFAULT_ARM[Motor.BASE], accel=Fraction(2000))
    arm = replace(DEFAULT_ARM, motors=(base, *DEFAULT_ARM.motors[1:]))
    lines: list[str] = []
    engine = Engine(arm, listener=tracer(arm, lines.append))
    engine.apply(parse("C!W!0,R,H,2000,1"), 0)
    engine.apply(parse("C!W!A,N,H,0,1"), 1_000_000_000)
    engine.advance(2_000_000_000)
    assert "1.000000 #   motor 0 (base) run 1 cut: 750 half-steps made\n" in lines
    assert (
        "1.000000 #   motor 0 (base) run 2 (slowing to rest): 250 half-steps (counter +1 "
        "each), ramped: slowing down from 1000 half-steps/s to rest over 250 half-steps, "
        "resting on half-step 250 of the run at 1.500000\n"
    ) in lines
    assert "1.500000 #   motor 0 (base) run 2 over: 250 half-steps made\n" in lines


def test_a_run_cut_at_a_limit_by_a_correction_is_named() -> None:
    run = Run(7, Motor.SHOULDER, 1, 4 * MS, 1 * MS, 5)
    assert describe(RunShortened(3 * MS, run, 8 * MS), DEFAULT_ARM) == (
        "  motor 1 (shoulder) run 7 cut to 5 half-steps at a soft limit (a correction)"
    )
