"""Soft limits with ramps (decisions.md 8 and 9): the chain's check walks the
chain as the engine will run it, ramped motions included.

The property: wherever the walk says the chain as queued ends (``Tail``),
the engine ends there too, for random scripts on arms with ramps and
limits; and a move the walk took never meets the engine's safety net.
"""

from __future__ import annotations

from fractions import Fraction

from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine import ramp
from halfstep.engine.limits import Tail, Walk, chain_error
from halfstep.engine.session import Session
from halfstep.protocol import parse
from halfstep.protocol.model import MOTORS, ChainModifier, WaitMode
from halfstep.protocol.replies import Error, format_reply
from rigs.arms import limited_arm

MS = 1_000_000
S = 1000 * MS


def test_a_move_its_way_too_fast_is_checked_on_its_far_point() -> None:
    """Motor 0 at 750 going up at 1,000 half-steps a second (A = 2000) needs
    250 to stop: ``R,H,50`` ends on 800 but first rests on 1,000. With a max
    of 900 the walk refuses it on that far point, not on its end. (A motion
    the engine planned under the same limits never gets there: this one is
    given to the walk as it stands.)"""
    arm = limited_arm([2000, None, None, None, None, None], [(None, 900)] + [(None, None)] * 5)
    (going,) = ramp.keep_rate(ramp.at_rest(0), 1, MS, ramp.accel_per_ns2(2000))
    assert going.steps_by(S) == 750
    zero = [0] * 6
    tail = Tail([750, *zero[1:]], [750, *zero[1:]], [Fraction(0)] * 6, t_ns=S)
    tail.motions[0] = (going,)
    walk = Walk(arm, [False] * 6, tail)
    move = parse("A!W!0,R,H,50,1", arm)
    assert isinstance(move, ChainModifier)
    walk.queued([(WaitMode.WAIT, move.instruction_set)])
    assert walk.error == Error("soft limit: motor 0 would reach 1000, its max is 900")
    wide = limited_arm([2000, None, None, None, None, None], [(None, 1000)] + [(None, None)] * 5)
    tail = Tail([750, *zero[1:]], [750, *zero[1:]], [Fraction(0)] * 6, t_ns=S)
    tail.motions[0] = (going,)
    walk = Walk(wide, [False] * 6, tail)
    walk.queued([(WaitMode.WAIT, move.instruction_set)])
    assert walk.error is None
    assert walk.tail.positions[0] == 800 and walk.tail.motions[0] == ()


def test_u_toward_a_limit_in_a_queued_set_is_walked_as_the_engine_runs_it() -> None:
    arm = limited_arm([2000, None, None, None, None, None], [(-10, 700)] + [(None, None)] * 5)
    session = Session(arm, robot=False)
    assert format_reply(session.answer("C!W!0,R,U,0,1", 0)) == "OK"  # rests on 700
    assert format_reply(session.answer("A!W!0,R,H,1,1", 0)).startswith("ERR soft limit")
    assert format_reply(session.answer("A!W!0,L,H,710,1", 0)) == "OK"
    assert format_reply(session.answer("A!W!0,L,H,1,1", 0)).startswith("ERR soft limit")
    assert session.answer("I!!", 60 * S).values[0] == -10  # type: ignore[union-attr]


_VALUES = st.sampled_from(["0", "1", "7", "40", "300", "0.5", "0.02", "0.3", "2"])


@st.composite
def _instruction(draw: st.DrawFn) -> str:
    motor = draw(st.sampled_from("0123"))
    rotation = draw(st.sampled_from("LRNI"))
    unit = "U" if rotation == "I" else draw(st.sampled_from("HDSU"))
    value = "0" if unit == "U" else draw(_VALUES)
    return f"{motor},{rotation},{unit},{value},{draw(st.sampled_from(['1', '2']))}"


@st.composite
def _line(draw: st.DrawFn) -> str:
    if draw(st.integers(0, 10)) == 0:
        return draw(st.sampled_from(["C!!", "C!W!A,N,H,0,1", "HOME HERE"]))
    body = "|".join(draw(st.lists(_instruction(), min_size=1, max_size=2)))
    return f"{draw(st.sampled_from('CAAM'))}!{draw(st.sampled_from('WND'))}!{body}"


@settings(max_examples=250, deadline=None)
@given(
    st.lists(st.sampled_from([None, 2000, 50_000, 10**6]), min_size=6, max_size=6),
    st.lists(
        st.sampled_from([(None, None), (-300, 400), (0, 1000), (-5000, 5000)]),
        min_size=6,
        max_size=6,
    ),
    st.lists(st.tuples(st.sampled_from([0, 0, 30 * MS, 300 * MS, S]), _line()), max_size=10),
)
def test_the_walk_ends_where_the_engine_ends(
    accels: list[int | None],
    bounds: list[tuple[int | None, int | None]],
    script: list[tuple[int, str]],
) -> None:
    arm = limited_arm(accels, bounds)
    session = Session(arm, robot=False)
    engine = session.engine
    now = 0
    for gap, line in script:
        now += gap
        session.answer(line, now)
    engine.take_limit_stops()
    probe = parse("A!W!0,N,S,0,1", arm)
    assert isinstance(probe, ChainModifier)
    error, tail = chain_error(engine, list(engine.homed()), probe, None)
    assert error is None
    if tail is None or not tail.reachable or not tail.known:
        return
    if any(run.count is None for motion in tail.motions for run in motion):
        return  # a motion without end: no end to compare
    expected = [
        tail.positions[m]
        + sum(r.direction * ((r.count or 0) - r.steps_by(tail.t_ns)) for r in tail.motions[m])
        for m in MOTORS
    ]
    session.answer("I!!", max(now, tail.t_ns) + 1000 * S)
    assert engine.idle
    assert list(engine.positions()) == expected
