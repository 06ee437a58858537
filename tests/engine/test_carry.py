"""The carry: fractional H and D moves never drift (decisions.md, section 3)."""

from __future__ import annotations

from fractions import Fraction

from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine import InstructionStarted
from halfstep.protocol.model import Motor

from . import MS, Rig, counters

SCALE = Fraction(4096, 360)


def _run_moves(rig: Rig, lines: list[str], motor: int = 0) -> list[int]:
    """Send each move once the one before has ended; return the counter after each."""
    after = []
    for line in lines:
        rig.send(line, rig.engine.now_ns)
        deadline = rig.engine.next_deadline()
        rig.engine.advance(rig.engine.now_ns if deadline is None else deadline)
        assert rig.engine.idle
        after.append(rig.engine.counters()[motor])
    return after


def test_three_half_half_steps_make_one_and_a_half() -> None:
    rig = Rig()
    after = _run_moves(rig, ["0,R,H,0.5,1"] * 3)
    # round() is half to even: 0.5 -> 0, then 1.0 -> 1, then 0.5 -> 0.
    assert after == [0, 1, 1]
    for k, counter in enumerate(after, start=1):
        assert abs(counter - Fraction(k, 2)) <= Fraction(1, 2)
    assert rig.engine.carry(Motor.BASE) == Fraction(1, 2)
    ends = [e.end_ns for e in rig.of(InstructionStarted)]
    assert ends == [0, MS, MS]  # the move that makes a step lasts one interval


def test_ten_one_degree_moves_make_round_of_the_exact_total() -> None:
    rig = Rig()
    after = _run_moves(rig, ["1,L,D,1,1"] * 10, motor=1)
    assert after == [-round(k * SCALE) for k in range(1, 11)]
    assert after[-1] == -114  # not 10 * -11 = -110
    steps = [e.run.count if e.run else 0 for e in rig.of(InstructionStarted)]
    assert steps == [11, 12, 11, 12, 11, 11, 12, 11, 11, 12]
    assert rig.engine.now_ns == 114 * MS


def test_the_carry_of_a_degree_move_feeds_a_half_step_move() -> None:
    rig = Rig()
    # 11.378 -> 11 steps, 0.378 carried; 0.2 + 0.378 -> 1 step.
    assert _run_moves(rig, ["0,R,D,1,1", "0,R,H,0.2,1"]) == [11, 12]
    assert rig.engine.carry(Motor.BASE) == SCALE + Fraction(1, 5) - 12


def test_left_and_right_share_one_carry() -> None:
    rig = Rig()
    # +0.5 -> 0 (carry .5); then -1.5 from .5 is -1 -> one step left.
    assert _run_moves(rig, ["0,R,H,0.5,1", "0,L,H,1.5,1"]) == [0, -1]
    assert rig.engine.carry(Motor.BASE) == 0


def test_each_motor_has_its_own_carry() -> None:
    rig = Rig()
    _run_moves(rig, ["0,R,H,0.5,1|1,R,H,0.3,1"])
    assert (rig.engine.carry(Motor.BASE), rig.engine.carry(Motor.SHOULDER)) == (
        Fraction(1, 2),
        Fraction(3, 10),
    )
    assert rig.engine.carry(Motor.ELBOW) == 0
    _run_moves(rig, ["1,R,H,0.3,1"], motor=1)
    assert rig.engine.counters() == counters((1, 1))
    assert rig.engine.carry(Motor.BASE) == Fraction(1, 2)


def test_moves_in_seconds_or_unlimited_leave_the_carry_alone() -> None:
    rig = Rig()
    _run_moves(rig, ["0,R,H,0.5,1", "0,R,S,0.003,1", "0,N,S,0.001,1"])
    assert rig.engine.carry(Motor.BASE) == Fraction(1, 2)
    rig.send("0,L,U,0,1", rig.engine.now_ns)
    rig.send("C!W!0,N,U,0,1", rig.engine.now_ns + 2 * MS)
    assert rig.engine.carry(Motor.BASE) == Fraction(1, 2)
    assert _run_moves(rig, ["0,R,H,0.5,1"])[-1] == 3 - 2 + 1


def test_the_carry_lasts_across_sets_of_a_chain() -> None:
    rig = Rig()
    for _ in range(4):
        rig.send("A!W!0,R,H,0.25,1|1,L,D,0.5,1", 0)
    rig.engine.advance(1_000 * MS)
    # 4 x 0.25 = 1 half-step; 4 x 0.5 degree = 22.76 -> 23.
    assert rig.engine.counters() == counters((0, 1), (1, -23))


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from("LR"),
            st.sampled_from("HD"),
            st.integers(min_value=0, max_value=3000),
        ),
        min_size=1,
        max_size=12,
    )
)
def test_a_series_of_moves_stays_within_half_a_step_of_the_exact_total(
    moves: list[tuple[str, str, int]],
) -> None:
    rig = Rig()
    exact = Fraction(0)
    for rotation, unit, thousandths in moves:
        value = Fraction(thousandths, 1000)
        text = f"{thousandths // 1000}.{thousandths % 1000:03d}"
        [counter] = _run_moves(rig, [f"2,{rotation},{unit},{text},1"], motor=2)
        exact += (1 if rotation == "R" else -1) * value * (SCALE if unit == "D" else 1)
        assert abs(counter - exact) <= Fraction(1, 2)
        assert counter - exact == -rig.engine.carry(Motor.ELBOW)
