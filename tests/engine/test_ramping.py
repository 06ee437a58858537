"""``engine/ramping.py``: the ramped planning the engine and the limits' walk share."""

from __future__ import annotations

from fractions import Fraction

from halfstep.engine import ramp
from halfstep.engine.ramping import clip_ramped, end_position, reach, shifted

MS = 1_000_000
S = 1000 * MS
A = ramp.accel_per_ns2(2000)


def test_shifted_moves_every_step_by_the_same_time() -> None:
    (run,) = ramp.move(ramp.at_rest(0), 1, 2000, MS, A)
    later = shifted(run, 7 * MS + 3)
    assert later.t0 == run.t0 + 7 * MS + 3 and later.count == run.count
    for k in (1, 2, 250, 251, 1000, 1750, 1999, 2000):
        assert later.time_of_step(k) == run.time_of_step(k) + 7 * MS + 3
    assert later.steps_by(S + 7 * MS + 3) == run.steps_by(S)
    assert shifted(run, 0) is run
    (going,) = ramp.keep_rate(ramp.at_rest(0), -1, MS, A)
    assert shifted(going, S).time_of_step(10**6) == going.time_of_step(10**6) + S


def test_reach_and_end_of_a_motion_that_overshoots_and_comes_back() -> None:
    (going,) = ramp.keep_rate(ramp.at_rest(0), 1, MS, A)
    _, state = going.cut(S)  # 750 half-steps, 1,000 a second
    runs = ramp.move(state, 1, 100, MS, A)  # 100 more from 750: needs 250 to stop
    assert [r.direction for r in runs] == [1, -1]
    assert reach(runs, 750) == (750, 1000)
    assert end_position(runs, 750) == 850
    assert reach((going,), 0) == (0, None)


def test_clip_ramped_rests_on_the_bound_or_slows_as_near_as_it_can() -> None:
    (going,) = ramp.keep_rate(ramp.at_rest(0), 1, MS, A)
    # From rest: a U toward a max of 700 becomes a move that rests on it.
    clipped = clip_ramped(
        (going,), ramp.at_rest(0), direction=1, bound=700, position=0, interval_ns=MS, accel=A
    )
    assert clipped is not None and end_position(clipped, 0) == 700
    assert clipped[-1].state_at_end().at_rest
    # Within the bound: kept as it is.
    (short,) = ramp.move(ramp.at_rest(0), 1, 100, MS, A)
    assert (
        clip_ramped(
            (short,), ramp.at_rest(0), direction=1, bound=700, position=0, interval_ns=MS, accel=A
        )
        is None
    )
    # At 750 going 1,000 a second with the max at 800: 250 to stop, 50 of room.
    _, state = going.cut(S)
    (slow,) = ramp.keep_rate(state, 1, MS, A)
    clipped = clip_ramped(
        (slow,), state, direction=1, bound=800, position=750, interval_ns=MS, accel=A
    )
    assert clipped is not None and end_position(clipped, 750) == 1000
    assert clipped[0].phases[0].acc == -A
    # Going down, a U up toward the max: slows to rest first, then to the bound.
    (down,) = ramp.keep_rate(ramp.at_rest(0), -1, MS, A)
    _, state = down.cut(S)  # at -750, 1,000 a second down
    up = ramp.keep_rate(state, 1, MS, A)
    clipped = clip_ramped(up, state, direction=1, bound=0, position=-750, interval_ns=MS, accel=A)
    assert clipped is not None
    assert [r.direction for r in clipped] == [-1, 1]
    assert end_position(clipped, -750) == 0
    assert reach(clipped, -750) == (-1000, 0)
    assert Fraction(clipped[0].v0) == Fraction(1, MS)
