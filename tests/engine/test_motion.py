"""``plan_instruction``: one instruction on one motor, as a pure function of its inputs."""

from __future__ import annotations

from fractions import Fraction

import pytest

from halfstep.engine.motion import NO_CARRY, Planned, plan_instruction
from halfstep.protocol import DEFAULT_ARM, parse
from halfstep.protocol.model import Instruction, Motor

MS = 1_000_000
T0 = 5 * MS


def instruction(text: str) -> Instruction:
    command = parse(text)
    return command.instruction_set.instructions[0]  # type: ignore[union-attr]


def plan(
    text: str, *, counter: int = 0, carry: Fraction = NO_CARRY, interval_ns: int = MS
) -> Planned:
    return plan_instruction(
        instruction(text),
        DEFAULT_ARM[Motor.BASE],
        t0_ns=T0,
        interval_ns=interval_ns,
        counter=counter,
        carry=carry,
    )


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("0,R,H,3,1", Planned(1, 3, T0 + 3 * MS, NO_CARRY)),
        ("0,L,H,3,1", Planned(-1, 3, T0 + 3 * MS, NO_CARRY)),
        ("0,R,H,0,1", Planned(1, 0, T0, NO_CARRY)),
        ("0,N,H,3,1", Planned(-1, 0, T0 + 3 * MS, None)),  # waits, no step, no carry
        ("0,R,S,0.0105,1", Planned(1, 10, T0 + 10_500_000, None)),
        ("0,N,S,1,1", Planned(-1, 0, T0 + 1_000 * MS, None)),
        ("0,R,U,0,1", Planned(1, None, None, None)),  # no end of its own
        ("0,N,U,0,1", Planned(-1, 0, None, None)),
        # 10 degrees are 4096/36 = 113.78 half-steps: 114, 0.22 short of it.
        ("0,R,D,10,1", Planned(1, 114, T0 + 114 * MS, Fraction(-2, 9))),
    ],
)
def test_what_an_instruction_does(text: str, expected: Planned) -> None:
    assert plan(text) == expected


@pytest.mark.parametrize(
    ("counter", "expected"),
    [(-4, Planned(1, 4, T0 + 4 * MS, None)), (4, Planned(-1, 4, T0 + 4 * MS, None))],
)
def test_back_to_initial_goes_the_way_the_counter_says(counter: int, expected: Planned) -> None:
    assert plan("0,I,U,0,1", counter=counter) == expected
    assert plan("0,I,U,0,1", counter=0) == Planned(1, 0, T0, None)


def test_the_carry_joins_the_steps_and_what_is_left_is_kept() -> None:
    # 1.25 half-steps with a carry of +0.5 make 1.75: 2 steps, 0.25 short.
    assert plan("0,R,H,1.25,1", carry=Fraction(1, 2)) == Planned(1, 2, T0 + 2 * MS, Fraction(-1, 4))
    # Left: the carry counts against the move: 0.5 - 1.25 = -0.75, 1 step, 0.25 over.
    assert plan("0,L,H,1.25,1", carry=Fraction(1, 2)) == Planned(-1, 1, T0 + 1 * MS, Fraction(1, 4))


def test_the_interval_given_is_the_one_used() -> None:
    assert plan("0,R,H,3,2", interval_ns=2 * MS) == Planned(1, 3, T0 + 6 * MS, NO_CARRY)
