"""Ramps from a line to a step (decisions.md 8), in virtual time: ``serve``
makes the steps ``simulate`` shows, one lead after each line's arrival.

The rig is the session, a ``StepTimer`` on the recording robot and a number
for the time (``rig.py``); the lead is 3 ms. Motor 0 has ``accel = 2000``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.cli.simulate import ScriptLine, run_script
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec
from halfstep.protocol.replies import OK, Counters, format_reply
from rigs.lines import chain_line

from .rig import LEAD, MS, Rig

S = 1000 * MS
ARM = ArmSpec((replace(DEFAULT_ARM[0], accel=Fraction(2000)), *DEFAULT_ARM.motors[1:]))


def _ceil_sqrt(y: int) -> int:
    root = math.isqrt(y)
    return root if root * root == y else root + 1


def _trapezoid_ns(k: int) -> int:
    """``0,R,H,2000,1`` from rest at 0, A = 2000: step k."""
    if k <= 250:
        return math.isqrt(2 * k * 10**18 // 2000)
    if k <= 1750:
        return S // 2 + (k - 250) * MS
    return 5 * S // 2 - _ceil_sqrt((2000 - k) * 10**15)


def _due(rig: Rig, motor: int = 0) -> list[int]:
    return [s.due_ns for s in rig.robot.steps if s.motor == motor]


def test_the_robot_makes_each_ramped_step_at_its_instant_one_lead_later() -> None:
    rig = Rig(arm=ARM)
    rig.line("C!W!0,R,H,2000,1", 0)
    rig.run_to(3 * S)
    assert _due(rig) == [LEAD + _trapezoid_ns(k) for k in range(1, 2001)]
    assert all(s.at_ns == s.due_ns for s in rig.robot.steps), "none early, none late"
    assert rig.line("I!!", 3 * S) == Counters((2000, 0, 0, 0, 0, 0))
    assert rig.session.take_corrections() == []
    assert rig.session.unpaired == 0


def test_stop_all_from_speed_reaches_the_robot_ahead_of_its_steps() -> None:
    rig = Rig(arm=ARM)
    rig.line("C!W!0,R,H,2000,1", 0)
    rig.line("C!W!A,N,H,0,1", S)
    rig.line("A!W!1,R,H,2,1", S)
    rig.run_to(3 * S)
    due = _due(rig)
    assert len(due) == 1000 and due[749] <= S + LEAD < due[750]
    assert due[-1] == 3 * S // 2 + LEAD
    # The slow-down's steps: at A to rest on 1,000 at 1.5 s.
    assert due[750:] == [
        3 * S // 2 + LEAD - _ceil_sqrt((1000 - k) * 10**15) for k in range(751, 1001)
    ]
    assert _due(rig, 1) == [S + LEAD + MS, S + LEAD + 2 * MS]  # the next set at once
    assert list(rig.counters) == rig.made() == [1000, 2, 0, 0, 0, 0]
    assert rig.session.take_corrections() == []
    assert rig.session.unpaired == 0


def test_a_reversal_runs_queue_on_the_motor_and_the_ledger_pairs_each() -> None:
    rig = Rig(arm=ARM)
    rig.line("C!W!0,R,U,0,1", 0)
    rig.line("M!W!0,L,H,100,1", S)  # slows to rest on 1,000 at 1.5 s, then 100 back
    rig.line("M!W!0,R,H,10,1", S + 100 * MS)  # while still slowing: the same way again
    rig.run_to(10 * S)
    assert list(rig.counters) == rig.made()
    assert rig.session.take_corrections() == []
    assert rig.session.unpaired == 0
    script = [
        ScriptLine(1, 0, "C!W!0,R,U,0,1"),
        ScriptLine(2, S, "M!W!0,L,H,100,1"),
        ScriptLine(3, S + 100 * MS, "M!W!0,R,H,10,1"),
        ScriptLine(4, 10 * S, "I!!"),
    ]
    replies: list[str] = []
    run_script(script, ARM, replies.append)
    assert replies[-1].split(" ", 1)[1].rstrip("\n") == format_reply(rig.line("I!!", 10 * S))


def test_reinit_stops_a_ramped_motor_at_once() -> None:
    rig = Rig(arm=ARM, lead_ns=0)
    rig.line("C!W!0,R,U,0,1", 0)
    rig.line("R!!", S)
    rig.run_to(3 * S)
    assert rig.made()[0] == 750 == rig.counters[0]
    assert rig.session.unpaired == 0


def test_a_ramped_move_after_a_late_set_is_shifted_whole_never_in_a_burst() -> None:
    """decisions.md 3: a set reached late starts when it is reached; a ramped
    run then moves in time whole, every step of its motion as late as its start."""
    rig = Rig(arm=ARM, sets_per_turn=64, turn_ns=5 * MS)
    rig.line("C!W!1,R,H,2,1", 0)
    for _ in range(2_000):
        rig.line("A!W!A,N,S,0,1", 0)
    rig.line("A!W!0,R,H,2000,1", 0)
    rig.run_to(5 * S)
    (shift,) = rig.shifts
    assert 100 * MS < shift < 200 * MS
    start = LEAD + 2 * MS + shift
    assert _due(rig) == [start + _trapezoid_ns(k) for k in range(1, 2001)]
    assert all(s.late_ns == 0 for s in rig.robot.steps)
    assert rig.line("I!!", 6 * S) == Counters((2000, 2, 0, 0, 0, 0))
    assert rig.session.take_corrections() == []


def test_a_late_cut_of_a_ramped_run_is_corrected_to_the_steps_made() -> None:
    """A stall delivers a STOP ALL 12 ms late: the robot went on at 1,000 a
    second past the cut, then made the slow-down too. The ledger pairs each
    run with what the robot reports, and the counter counts what it made,
    a ``C!!`` before included (the steps due by the reset count no more)."""
    rig = Rig(arm=ARM)
    rig.line("C!W!0,R,U,0,1", 0)
    rig.line("C!!", S)
    rig.run_to(3 * S // 2)
    rig.delay_ns = 12 * MS
    rig.line("C!W!A,N,H,0,1", 3 * S // 2)
    rig.run_to(5 * S)
    (correction,) = rig.session.take_corrections()
    late = correction.made - correction.planned
    assert correction.planned == 1250 and 0 < late <= 12  # 1,250: due by the cut at 1.503 s
    made = rig.made()[0]
    assert made == 1250 + late + 250  # then the slow-down, 250 more
    # The C!! took effect at 1.003 s, when 750 were due: those count no more.
    assert rig.line("I!!", 6 * S) == Counters((made - 750, 0, 0, 0, 0, 0))
    assert rig.session.unpaired == 0


def test_reinit_one_lead_ahead_counts_what_the_robot_made() -> None:
    """``R!!`` stops the robot at once, not one lead later: the engine cut the
    ramped run at arrival plus the lead, the robot made fewer, and the
    counter is corrected to those (an expected correction)."""
    rig = Rig(arm=ARM)
    rig.line("C!W!0,R,U,0,1", 0)
    rig.line("R!!", S)
    rig.run_to(3 * S)
    made = rig.made()[0]
    assert made == 747  # at 1 s the robot is 3 ms behind the engine (750 at 1.003 s)
    assert rig.counters[0] == made
    (correction,) = rig.session.take_corrections()
    assert correction.expected and correction.made == made
    assert rig.session.unpaired == 0


def test_stop_all_during_a_catch_up_lets_a_ramped_motor_slow_to_rest() -> None:
    """decisions.md 8: a STOP ALL that comes while the engine works through a
    chain of sets that take no time drops them, and a ramped motor slowing
    to rest goes on to rest: the robot makes its 250 half-steps of the
    slow-down (it was halted dead at 749, and its counter corrected)."""
    rig = Rig(arm=ARM, sets_per_turn=2, turn_ns=2 * MS)
    rig.line("C!W!0,R,U,0,1", 0)
    rig.line("C!W!1,R,H,1,1", S)  # the base slows to rest on 1,000
    for _ in range(200):
        rig.submit("A!W!1,R,H,0,1", S)  # sets that take no time
    rig.run_to(S + 2 * MS)
    assert rig.session.behind
    assert rig.line("C!W!A,N,H,0,1", S + 2 * MS) == OK
    rig.run_to(3 * S)
    assert rig.made() == [1000, 1, 0, 0, 0, 0]
    assert rig.counters == (1000, 1, 0, 0, 0, 0)
    assert rig.session.take_corrections() == []
    assert rig.session.unpaired == 0


_VALUES = st.sampled_from(["0", "1", "7", "40", "0.5", "0.02", "0.3", "2"])


_LINES = chain_line(values=_VALUES, words=("I!!", "C!!", "C!W!A,N,H,0,1", "STATUS"))


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.sampled_from([None, 2000, 10**6]), min_size=4, max_size=4),
    st.lists(st.tuples(st.sampled_from([0, MS, 40 * MS, 300 * MS]), _LINES), max_size=12),
)
def test_the_robot_makes_exactly_the_steps_the_counters_count(
    accels: list[int | None], script: list[tuple[int, str]]
) -> None:
    """Random scripts with ramps on some motors, through the step timer one
    lead ahead: once every motor is at rest, each counter is what the robot
    made (scripts with a C!! aside), with no correction at all."""
    arm = ArmSpec(
        tuple(
            replace(spec, accel=None if accel is None else Fraction(accel))
            for spec, accel in zip(DEFAULT_ARM.motors, [*accels, None, None], strict=True)
        )
    )
    rig = Rig(arm=arm)
    now = 0
    for gap, text in script:
        now += gap
        rig.line(text, now)
    rig.line("C!W!A,N,H,0,1", now)
    rig.run_to(now + 200 * S)
    assert rig.session.take_corrections() == []
    assert rig.session.unpaired == 0
    if all(text != "C!!" for _, text in script):
        assert list(rig.counters) == rig.made()


@pytest.mark.parametrize("ramped", [False, True])
def test_a_run_after_a_late_cut_follows_the_steps_made_with_no_burst(ramped: bool) -> None:
    """decisions.md 3, no burst: a replace reaches the robot 30 ms late, so
    the old run made its steps past the cut until then and the new run's
    first steps are overdue. The new run starts from the old one's last
    step, at its own spacing: never two steps at one instant."""
    rig = Rig(arm=ARM if ramped else DEFAULT_ARM)
    rig.line("C!W!0,L,U,0,1", 0)
    rig.run_to(S)
    rig.delay_ns = 30 * MS
    rig.line("C!W!0,L,U,0,2", S)
    rig.delay_ns = 0
    rig.run_to(2 * S)
    times = [s.at_ns for s in rig.robot.steps if s.motor == 0]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert min(gaps) >= MS // 2  # the fastest spacing either run plans is 1 ms
    rig.line("C!W!A,N,H,0,1", 2 * S)
    rig.run_to(5 * S)
    assert list(rig.counters) == rig.made()
    assert rig.session.unpaired == 0
