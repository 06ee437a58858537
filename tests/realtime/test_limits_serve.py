"""Soft limits on the robot's every step (decisions.md 9), the whole path in
virtual time: ramped or not, through catch-ups (``sets_per_turn``) and plan
changes that reach the robot late, but within the lead.

The engine's own checks (tests/engine/test_ramps_limits.py,
tests/engine/test_ramps_positions.py) judge the plan; here the judge is the
recording ``SimRobot`` behind a ``StepTimer`` (``rig.py``): with limits that
always hold, no step the robot makes takes a motor outside them, every run
ends on both sides, and once at rest each counter is the robot's steps.

A plan change later than the lead is a stall: the robot makes steps past a
cut before it arrives, and the counters say so (docs/server.md, "Timing").
The move after the cut was planned from the cut; once the robot reports the
old run, the correction stops that move at the limit again from where the
motor really is (``test_a_late_cut_...``). A motor that reached the limit
before the report crosses it by the steps it made past it, and its counter
says so.
"""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.protocol.replies import format_reply
from realtime.rig import LEAD, MS, Rig
from rigs.arms import limited_arm
from rigs.lines import chain_line

S = 1000 * MS
_VALUES = st.sampled_from(["0", "1", "7", "40", "300", "0.5", "0.02", "0.3", "2"])


_LINES = chain_line(
    values=_VALUES,
    units="HSU",
    actions="CAAM",
    words=("C!W!A,N,H,0,1", "I!!", "STATUS", "R!!"),
    one_word_in=9,
)


_BOUNDS = st.lists(
    st.sampled_from([(None, None), (-300, 400), (0, 1000), (-50, None), (None, 5)]),
    min_size=4,
    max_size=4,
)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.sampled_from([None, 2000, 50_000, 10**6]), min_size=4, max_size=4),
    _BOUNDS,
    st.lists(
        st.tuples(
            st.sampled_from([0, 0, MS, 20 * MS, 300 * MS]),
            _LINES,
            st.sampled_from([0, 0, LEAD - MS]),
        ),
        max_size=14,
    ),
    st.sampled_from([None, 2]),
    st.sampled_from([0, 100_000, 2 * MS]),
)
def test_no_step_of_the_robot_leaves_the_limits(
    accels: list[int | None],
    bounds: list[tuple[int | None, int | None]],
    script: list[tuple[int, str, int]],
    sets_per_turn: int | None,
    turn_ns: int,
) -> None:
    arm = limited_arm(accels, bounds)
    rig = Rig(arm=arm, sets_per_turn=sets_per_turn, turn_ns=turn_ns)
    rig.run_to(rig.play(script) + 200 * S)
    assert rig.session.unpaired == 0, "every run ended on both sides"
    assert list(rig.counters) == rig.made()  # no C!! among the lines
    here = [0] * 6
    for step in rig.robot.steps:
        here[step.motor] += step.direction
        low, high = arm.motors[step.motor].min, arm.motors[step.motor].max
        assert low is None or here[step.motor] >= low, (step, here)
        assert high is None or here[step.motor] <= high, (step, here)


@pytest.mark.parametrize("accel", [None, 2000])
def test_a_late_cut_leaves_the_robot_on_the_limit_not_past_it(accel: int | None) -> None:
    """A replace reaches the robot 30 ms late: the old run (toward max 2000)
    makes 26 steps past its cut, and the new move, planned from the cut to
    stop on 2000, would have ended 26 past it. Once the robot reports them
    it is cut again, by count (the robot runs it late, shifted by the stall,
    and a cut by count keeps its steps all the same): it ends on 2000
    exactly, and the counters are the robot's steps."""
    rig = Rig(arm=limited_arm([accel], [(None, 2000)]))
    assert format_reply(rig.line("C!W!0,R,U,0,1", 0)) == "OK"
    rig.run_to(S)
    rig.delay_ns = 30 * MS
    rig.line("C!W!0,R,U,0,1", S)
    rig.delay_ns = 0
    rig.run_to(10 * S)
    assert rig.made()[0] == 2000
    assert list(rig.counters) == rig.made()
    assert rig.session.unpaired == 0
    times = [s.at_ns for s in rig.robot.steps if s.motor == 0]
    assert min(b - a for a, b in itertools.pairwise(times)) >= MS // 2  # no burst
    (corrected,) = rig.session.take_corrections()  # the late cut's steps past it
    assert (corrected.motor.value, corrected.delta) == (0, 26)
    assert any(s.position == 2000 and s.t_ns > S for s in rig.session.take_limit_stops())


@pytest.mark.parametrize("phase_us", [100, 600, 900])
def test_a_ramped_move_stopped_on_the_limit_after_a_stall_makes_no_burst(phase_us: int) -> None:
    """As above, ramped, with a ``STATUS`` just before the late cut arrives:
    the engine's time, where the correction plans the move again to rest on
    the limit, then falls between two steps. The move it was keeps its
    count (by count), late by the stall; the new plan's first step follows
    its last one at the plan's spacing, as it would within one run, not the
    part of a spacing left after the correction's instant (a burst)."""
    rig = Rig(arm=limited_arm([2000], [(None, 2000)]))
    assert format_reply(rig.line("C!W!0,R,U,0,1", 0)) == "OK"
    rig.run_to(S)
    rig.delay_ns = 30 * MS
    rig.line("C!W!0,R,U,0,1", S)
    rig.delay_ns = 0
    rig.line("STATUS", S + 29 * MS + phase_us * 1000)
    rig.run_to(10 * S)
    assert rig.made()[0] == 2000
    assert list(rig.counters) == rig.made()
    assert rig.session.unpaired == 0
    times = [s.at_ns for s in rig.robot.steps if s.motor == 0]
    # At full speed (1 ms) until the slow-down: no two steps closer than half of it.
    assert min(b - a for a, b in itertools.pairwise(times)) >= MS // 2


@pytest.mark.parametrize("phase_us", [250, 625, 875])
def test_a_ramped_move_after_a_late_cut_makes_no_burst(phase_us: int) -> None:
    """A ramped replace between two steps reaches the robot 30 ms late: the
    old run made steps past its cut until it came, and the new move, planned
    from the cut, goes on from an instant between two steps. Its first step
    follows the old run's last at the plan's spacing, not the part of one
    left after the cut's instant (a burst)."""
    rig = Rig(arm=limited_arm([2000], [(None, None)]))
    assert format_reply(rig.line("C!W!0,R,U,0,1", 0)) == "OK"
    rig.run_to(S)
    rig.delay_ns = 30 * MS
    rig.line("C!W!0,R,H,1000,1", S + phase_us * 1000)
    rig.delay_ns = 0
    rig.run_to(10 * S)
    assert list(rig.counters) == rig.made()
    assert rig.session.unpaired == 0
    times = [s.at_ns for s in rig.robot.steps if s.motor == 0]
    assert min(b - a for a, b in itertools.pairwise(times)) >= MS // 2


@settings(max_examples=120, deadline=None)
@given(
    st.lists(st.sampled_from([None, 2000, 50_000]), min_size=4, max_size=4),
    _BOUNDS,
    st.lists(
        st.tuples(
            st.sampled_from([0, MS, 20 * MS, 300 * MS]),
            _LINES,
            st.sampled_from([0, 0, 30 * MS, 100 * MS]),  # later than the lead: a stall
        ),
        max_size=12,
    ),
)
def test_stalls_under_soft_limits_keep_the_counts_and_make_no_burst(
    accels: list[int | None],
    bounds: list[tuple[int | None, int | None]],
    script: list[tuple[int, str, int]],
) -> None:
    """Plan changes that reach the robot late, so that cuts come after steps
    past them and corrections re-clip moves to the limits (by count): every
    run still ends on both sides, the counters are the robot's steps, and no
    motor makes two steps at one instant."""
    rig = Rig(arm=limited_arm(accels, bounds))
    rig.run_to(rig.play(script) + 200 * S)
    assert rig.session.unpaired == 0, "every run ended on both sides"
    assert list(rig.counters) == rig.made()  # no C!! among the lines
    last: dict[int, int] = {}
    for step in rig.robot.steps:
        assert step.at_ns > last.get(step.motor, -1), step
        last[step.motor] = step.at_ns
